"""``mmpa monitor``: a local web page of the runners' streams (tree, IPE, images, events).

:mod:`.robots` which robots and how their buses are reached, :mod:`.feed` one robot's
subscriptions (mmpa_bt.app.run_state), :mod:`.server` the FastAPI app, the WebSocket push and
uvicorn; ``static/`` the page (no CDN: served from the package).
"""

#: where ``mmpa monitor`` listens for the runners of simulated robots (``mmpa run`` connects to it)
MONITOR_ENDPOINT = "tcp/127.0.0.1:7448"
