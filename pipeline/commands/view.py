"""`seafloor view DIVE [--out DIR] [--port N] [--no-browser]`: serve the dive's products on localhost and open the
viewer (products/viewer/index.html), writing it first when it is missing or older than the installed bundle."""

from __future__ import annotations

import argparse
import logging

NAME = "view"
HELP = "open the dive in the browser viewer: the 3D model, the maps, the tracks (serves the products on localhost)"

logger = logging.getLogger(__name__)

MIME_TYPES = {".glb": "model/gltf-binary", ".gltf": "model/gltf+json", ".b3dm": "application/octet-stream",
              ".json": "application/json", ".geojson": "application/geo+json", ".tif": "image/tiff",
              ".tiff": "image/tiff", ".js": "text/javascript", ".mjs": "text/javascript", ".css": "text/css",
              ".png": "image/png", ".ply": "application/octet-stream", ".npz": "application/octet-stream"}
"""What the server sends as Content-Type by extension (the system's mime.types may lack the 3D formats)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dive", metavar="DIVE", help="the dive folder (processed)")
    parser.add_argument("--out", metavar="DIR", help="the products folder (default DIVE/products)")
    parser.add_argument("--port", type=int, default=8470, metavar="N",
                        help="localhost port to serve on (default 8470; 0: any free port)")
    parser.add_argument("--no-browser", action="store_true", help="serve only; print the address to open")
    parser.add_argument("--rewrite", action="store_true", help="write the viewer's files again before serving")


def make_server(products, port: int = 0, host: str = "127.0.0.1"):
    """A threading HTTP server of the products folder on localhost (server.server_address gives the port)."""
    import functools
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    class Handler(SimpleHTTPRequestHandler):
        extensions_map = {**SimpleHTTPRequestHandler.extensions_map, **MIME_TYPES}

        def log_message(self, format, *args):  # noqa: A002 - the base class's name
            logger.debug("view: %s", format % args)

    return ThreadingHTTPServer((host, port), functools.partial(Handler, directory=str(products)))


def run(args: argparse.Namespace) -> int:
    import webbrowser

    from pipeline.dive import Dive
    from pipeline.stages_viewer import write_dive_viewer
    from viewer.build import STATIC

    dive = Dive(args.dive, args.out)
    page = dive.path("viewer", make_parent=False)
    stale = not page.exists() or not dive.path("viewer_manifest", make_parent=False).exists() or (
        (STATIC / "viewer.js").exists() and (page.parent / "viewer.js").exists()
        and (STATIC / "viewer.js").stat().st_mtime > (page.parent / "viewer.js").stat().st_mtime)
    if stale or args.rewrite:
        res = write_dive_viewer(dive)
        for what, why in res["left_out"].items():
            print(f"view: left out {what}: {why}")
    server = make_server(dive.products, args.port)
    url = f"http://127.0.0.1:{server.server_address[1]}/{page.relative_to(dive.products).as_posix()}"
    print(f"view: serving {dive.products} at {url} (Ctrl-C to stop)")
    if not args.no_browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("view: stopped")
    finally:
        server.server_close()
    return 0
