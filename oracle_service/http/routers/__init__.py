"""One router per route module, made by ``_route.oracle_router``; ``oracle_service.http.app`` adds
their routes to the app."""
