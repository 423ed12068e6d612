"""The wire contract: the request and response models of the HTTP API.

:mod:`~oracle_service.contract.schemas` holds what a client sends and gets back (observations,
recommendations, labels, batches); :mod:`~oracle_service.contract.dashboard` the dashboard's
routes; :mod:`~oracle_service.contract.body` the rules by which a request body is read, the same
for the routes and the label worker. The trainer and macbf import only the schemas of the
service.
"""
