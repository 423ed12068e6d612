"""The HTTP layer: the app (:mod:`~oracle_service.http.app`), its composition root
(:mod:`~oracle_service.http.composition`), the routes' dependencies, the middleware, the body
rules, the uvicorn options and the routers."""
