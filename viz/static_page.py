"""Standalone HTML page replaying meshcat commands without a server."""

from __future__ import annotations

import base64
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from viz._meshcat import require_meshcat

__all__ = ["render_static_page", "write_text_atomically"]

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
