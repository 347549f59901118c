"""``hazfleet report --tiles URL_TEMPLATE``: the report's maps over the team's own tile
server's basemap (here a local HTTP server serving one-colour tiles): every tile of the
map's cover is asked of that server and drawn under the map; a server that is down
leaves the maps without it, in one note, and the report is still written; a template
without {z}, {x} and {y} is one line and exit 2."""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from matplotlib.image import imread  # noqa: E402

from fleet_link.geo import GeoPoint  # noqa: E402
from hazmodel.projection import AreaProjection  # noqa: E402
from hazmodel.scenario import load_scenario  # noqa: E402
from planner.cli import main  # noqa: E402
from planner.web.view import tile_cover  # noqa: E402
from tests.planner.web.test_web_monitor import _png  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
PLANT = ROOT / "missions" / "examples" / "plant.toml"
MAGENTA = (255, 0, 255)


@pytest.fixture
def tile_server():
    """(URL template, the paths asked) of a local server whose every tile is magenta."""
    asked: list[str] = []
    tile = _png(MAGENTA, 16)

    class Tiles(BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (http.server's name)
            asked.append(self.path)
            self.send_response(200)
            self.send_header("Content-Type", "image/png")
            self.send_header("Content-Length", str(len(tile)))
            self.end_headers()
            self.wfile.write(tile)

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Tiles)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/{{z}}/{{x}}/{{y}}.png", asked
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)


def _magenta(png: Path) -> float:
    """The share of the figure's pixels that are the tiles' magenta."""
    img = imread(png)[..., :3]
    return float((np.abs(img - np.array(MAGENTA) / 255.0).max(axis=-1) < 0.02).mean())


def test_the_maps_are_drawn_over_the_tile_servers_basemap(plant_experiment, tmp_path,
                                                          tile_server, capsys):
    template, asked = tile_server
    out = tmp_path / "tiled"
    assert main(["report", str(plant_experiment), "--out", str(out), "--tiles", template]) == 0
    sc = load_scenario(PLANT)
    cover = tile_cover(template, GeoPoint(sc.home.lat, sc.home.lon, sc.home.alt),
                       AreaProjection(sc.sites.half_width_km).extent_km)
    want = {urlparse(t["url"]).path for t in cover}
    assert len(cover) >= 4 and set(asked) == want  # every tile of the cover, nothing else
    assert f"basemap: {len(cover)} tiles" not in capsys.readouterr().out  # no failure note
    assert f"The maps' basemap: {len(cover)} tiles from `{template}`." in \
        (out / "report.md").read_text()
    plain = tmp_path / "plain"
    assert main(["report", str(plant_experiment), "--out", str(plain)]) == 0
    for stem in ("run_routes", "run_sensing_activity_map", "run_initial_hazard_map"):
        assert _magenta(plain / f"{stem}.png") == 0.0
        assert _magenta(out / f"{stem}.png") > 0.05, stem  # the map's area under the sites
    # the curves have no map: no basemap there
    assert _magenta(out / "run_curves.png") == 0.0


def test_a_tile_server_that_is_down_leaves_the_maps_without_it(plant_experiment, tmp_path,
                                                               capsys):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "down"
    assert main(["report", str(plant_experiment), "--out", str(out), "--tiles",
                 f"http://127.0.0.1:{port}/{{z}}/{{x}}/{{y}}.png"]) == 0
    said = capsys.readouterr().out
    notes = [line for line in said.splitlines() if line.startswith("note: basemap: tile ")]
    assert len(notes) == 1 and "the maps are drawn without it" in notes[0]
    assert _magenta(out / "run_routes.png") == 0.0 and (out / "report.md").is_file()


@pytest.mark.parametrize("template, problem", [
    ("http://t/{z}/{x}.png", "the template needs {z}, {x} and {y}"),
    ("file:///tmp/{z}/{x}/{y}.png", "an http:// or https:// URL"),
])
def test_a_bad_template_is_one_line_and_exit_2(plant_experiment, template, problem, capsys):
    assert main(["report", str(plant_experiment), "--tiles", template]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0]
