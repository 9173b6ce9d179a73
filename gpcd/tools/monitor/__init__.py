"""``gpcd monitor``: the live view, a separate unprivileged process serving a web page.

:mod:`.feed` reads the daemon's live feed (:mod:`gpcd.runtime.publish`), :mod:`.server` serves
the page, the status and the rows as Server-Sent Events (aiohttp, the ``monitor`` extra);
``static/`` holds the page and the vendored uPlot (MIT, ``uPlot.LICENSE``)."""
