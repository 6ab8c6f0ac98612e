"""The companion's live web view (the optional extra ``web``): feed.py, the newest-wins hand-off
from the tracking loop (no aiohttp); server.py, the aiohttp page, event stream and MJPEG video;
static/, the page itself (package data); options.py, the ``--web`` flags; truth.py, the
simulator's truth for the map; headless.py, a headless Chromium for the tests and benchmark."""
