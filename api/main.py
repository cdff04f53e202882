"""``uvicorn api.main:app``: the app built from the environment's settings."""

from api.app import create_app
from store.settings import ConfigurationError

try:
    app = create_app()
except ConfigurationError as error:  # one line, not a traceback, then exit
    raise SystemExit(f"mocap-pf API: configuration error: {error}") from None
