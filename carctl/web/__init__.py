"""The web HUD: telemetry, scan view, live parameters and hold-to-drive, served by aiohttp
inside the car's event loop (no CDN: the car is offline). It reads the car through
:class:`carctl.web.car_view.CarView` and never imports the runtime."""

from carctl.web.app import create_app
from carctl.web.auth import generate_token
from carctl.web.hub import HudHub
from carctl.web.site import bound_port, hud_url, start_site

__all__ = ["HudHub", "bound_port", "create_app", "generate_token", "hud_url", "start_site"]
