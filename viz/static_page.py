"""Standalone HTML page replaying meshcat commands without a server."""

from __future__ import annotations

import base64
import html
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from viz._meshcat import require_meshcat

__all__ = ["annotate_page", "render_static_page", "write_text_atomically"]

_COMMAND = """
fetch("data:application/octet-binary;base64,{}")
    .then(res => res.arrayBuffer())
    .then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));
"""

# Same page as meshcat's server returns for "get_scene", so both parse alike.
_PAGE = """<!DOCTYPE html>
<html>
    <head> <meta charset=utf-8> <title>MeshCat</title> </head>
    <body>
        <div id="meshcat-pane">
        </div>
        <script>
            {mainminjs}
        </script>
        <script>
            var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
            {commands}
        </script>
        <style>
            body {{margin: 0; }}
            #meshcat-pane {{
                width: 100vw;
                height: 100vh;
                overflow: hidden;
            }}
        </style>
        <script id="embedded-json"></script>
    </body>
</html>
"""


def render_static_page(commands: Iterable[bytes]) -> str:
    """Render msgpack-encoded meshcat commands into one self-contained HTML page.

    Args:
        commands: Encoded commands, replayed in order by the embedded viewer.

    Returns:
        HTML text embedding meshcat's viewer script and the commands in base64.
    """
    meshcat = require_meshcat()
    script = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    encoded = "".join(_COMMAND.format(base64.b64encode(c).decode("ascii")) for c in commands)
    return _PAGE.format(mainminjs=script.read_text(encoding="utf-8"), commands=encoded)


def annotate_page(
    page: str,
    *,
    title: str,
    lines: Sequence[str] = (),
    box_id: str = "scene-legend",
    target: Sequence[float] | None = None,
    eye: Sequence[float] | None = None,
    buttons: Sequence[tuple[str, str]] = (),
) -> str:
    """A static page with its title, a legend box in a corner, and the camera aimed.

    Args:
        page: A page of :func:`render_static_page` (or meshcat's own).
        title: The page's ``<title>``.
        lines: The legend's lines, plain text (escaped here).
        box_id: The ``id`` of the legend's ``<div>``.
        target: World point [m] the orbit controls turn about (default: meshcat's, the origin).
        eye: World position [m] of the camera (default: meshcat's).
        buttons: ``(label, script)`` pairs: a button in the box running the script (which sees
            the page's ``viewer``).

    Returns:
        The page with its title replaced, the box and the camera's script before ``</body>``.
    """
    out = page.replace("<title>MeshCat</title>", f"<title>{html.escape(title)}</title>", 1)
    controls = "".join(
        f'<button type="button" style="pointer-events:auto; margin:4px 4px 0 0;" '
        f'onclick="{html.escape(script, quote=True)}">{html.escape(label)}</button>'
        for label, script in buttons
    )
    box = (
        f'<div id="{html.escape(box_id, quote=True)}" style="position:absolute; left:8px; bottom:8px; '
        "padding:4px 8px; font:13px sans-serif; color:#eee; background:rgba(0,0,0,0.6); "
        f'pointer-events:none;">{"<br>".join(html.escape(line) for line in lines)}'
        f"{'<br>' + controls if controls else ''}</div>"
    )
    # meshcat's python API cannot move the orbit target; the page can, in three.js' y-up axes:
    # world (x, y, z) is (x, z, -y)
    steps = []
    if eye is not None:
        x, y, z = (float(v) for v in eye)
        steps.append(f"viewer.camera.position.set({x!r}, {z!r}, {-y!r});")
    if target is not None:
        x, y, z = (float(v) for v in target)
        steps.append(f"viewer.controls.target.set({x!r}, {z!r}, {-y!r});")
    aim = f"<script>{' '.join(steps)} viewer.controls.update(); viewer.set_dirty();</script>" if steps else ""
    return out.replace("</body>", box + "\n" + aim + "\n    </body>", 1)


def write_text_atomically(path: str | os.PathLike[str], text: str) -> Path:
    """Write text to a temporary file beside ``path``, then rename it onto ``path``.

    Readers see either the previous file or the complete new one, never a partial page.

    Returns:
        The absolute path written.
    """
    target = Path(path).resolve()
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes owner-only files; a saved page is meant to be shared.
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target
