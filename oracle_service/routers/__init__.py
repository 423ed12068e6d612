"""One APIRouter per route module; ``oracle_service.app`` includes them."""
