"""``hazfleet monitor --web``: a live map of a mission in the browser (no CDN, no internet).

:mod:`planner.web.view` turns the shared reducer's state into what the page draws;
:mod:`planner.web.server` serves the page and pushes the state with server-sent
events; ``static/`` holds the page (plain HTML, CSS and JavaScript drawing SVG).
"""
