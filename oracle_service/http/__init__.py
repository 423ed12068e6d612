"""The HTTP layer: the app (:mod:`~oracle_service.http.app`), its composition root
(:mod:`~oracle_service.http.composition`), the routes' dependencies, the middleware, the batch's
fast reader, the uvicorn options, the routers, the ``/docs`` pages
(:mod:`~oracle_service.http.docs`) and the dashboard's history
(:mod:`~oracle_service.http.history`). The body rules it reads requests by are the contract's
(:mod:`oracle_service.contract.body`); no other folder of the service imports this one."""
