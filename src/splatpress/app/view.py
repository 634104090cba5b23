"""``splatpress view``: the viewer page and a compressed scene, served on localhost or written to a folder.

The page (``splatpress/viewer/``: ``index.html``, the esbuild bundles of ``web/viewer`` with three.js, Spark and
the JavaScript decoder, and a style sheet) is package data built by ``npm run build`` in ``web/``; it needs no
network. The page learns the scene's file name from a ``<meta name="splatpress-file">`` tag written here, so an
exported folder holds exactly ``index.html``, the bundles and the file.
"""

from __future__ import annotations

import html
import os
import shutil
import tempfile
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path

from splatpress.codec.container import read_header
from splatpress.codec.files import file_kind, read_compressed
from splatpress.errors import InputError

#: The page's files in the package, besides index.html (which is written with the file's name).
PAGE_FILES = ("viewer.js", "worker.js", "style.css")


def viewer_dir() -> Path:
    """The folder of the built page in the installed package."""
    path = Path(str(resources.files("splatpress") / "viewer"))
    missing = [name for name in ("index.html", *PAGE_FILES) if not (path / name).is_file()]
    if missing:
        raise InputError(f"{path}: the viewer page is not built (missing {', '.join(missing)}; "
                         "run `npm ci && npm run build` in web/)")
    return path


def page_html(file_name: str) -> str:
    """index.html naming ``file_name`` as the scene to show."""
    template = (viewer_dir() / "index.html").read_text(encoding="utf-8")
    meta = f'<meta name="splatpress-file" content="{html.escape(file_name, quote=True)}">'
    return template.replace("<title>", f"{meta}\n<title>", 1)


def _checked(path: str | os.PathLike[str]) -> Path:
    """The path of a compressed file whose header and checksum are valid (one-line error otherwise)."""
    p = Path(path)
    if file_kind(p) == "spz":
        raise InputError(f"{p}: an SPZ file: this page shows .splatpress files; open it in any SPZ viewer "
                               "(Spark, SuperSplat) or compress the model to .splatpress")
    read_header(read_compressed(p), str(p))
    return p


def export(path: str | os.PathLike[str], output: str | os.PathLike[str]) -> Path:
    """Write a self-contained folder (index.html, the bundles and the file) to drop on any static host.

    The folder is assembled beside ``output`` and renamed into place, so a failure leaves nothing behind; an
    existing ``output`` must be an empty folder or one this function wrote (it holds an index.html)."""
    src = _checked(path)
    out = Path(output)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "index.html").is_file())):
        raise InputError(f"{out}: exists and is not an empty folder or an exported viewer")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        viewer = viewer_dir()
        for name in PAGE_FILES:
            shutil.copyfile(viewer / name, tmp / name)
        (tmp / "index.html").write_text(page_html(src.name), encoding="utf-8")
        shutil.copyfile(src, tmp / src.name)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


class _Handler(SimpleHTTPRequestHandler):
    """Serves the page's files, index.html naming the scene, and the scene itself; nothing else."""

    extensions_map = {**SimpleHTTPRequestHandler.extensions_map, ".js": "text/javascript",
                      ".splatpress": "application/octet-stream"}

    def __init__(self, *args, scene: Path, index: bytes, **kwargs) -> None:  # type: ignore[no-untyped-def]
        self.scene = scene
        self.index = index
        super().__init__(*args, directory=str(viewer_dir()), **kwargs)

    def do_GET(self) -> None:  # noqa: N802 (the http.server name)
        route = self.path.split("?", 1)[0]
        if route in ("/", "/index.html"):
            self._send(self.index, "text/html; charset=utf-8")
        elif route == "/" + self.scene.name:
            self._send(self.scene.read_bytes(), "application/octet-stream")
        elif route.lstrip("/") in PAGE_FILES:
            super().do_GET()
        else:
            self.send_error(404)

    def _send(self, body: bytes, content_type: str) -> None:
        self.send_response(200)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 (the http.server signature)
        pass


def make_server(path: str | os.PathLike[str], port: int = 8000, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """An HTTP server on ``host:port`` (port 0: any free port) showing the compressed file ``path``."""
    scene = _checked(path).resolve()
    index = page_html(scene.name).encode("utf-8")
    return ThreadingHTTPServer((host, port), partial(_Handler, scene=scene, index=index))


def serve(path: str | os.PathLike[str], port: int = 8000) -> None:
    """Serve the page and ``path`` on localhost until interrupted, printing the URL."""
    server = make_server(path, port)
    print(f"viewing {Path(path).name} at http://127.0.0.1:{server.server_address[1]}/ (Ctrl-C to stop)", flush=True)
    try:
        server.serve_forever()
    finally:
        server.server_close()
