"""The wire contract: the request and response models of the HTTP API.

:mod:`~oracle_service.contract.schemas` holds what a client sends and gets back (observations,
recommendations, labels, batches); :mod:`~oracle_service.contract.dashboard` the dashboard's
routes. The trainer and macbf import only this package of the service.
"""
