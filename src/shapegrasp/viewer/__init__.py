"""The 3D viewer in the browser (``shapegrasp view``, docs/VIEWER.md), on viser.

:func:`open_server` starts a viser server bound to this machine; :mod:`.scene` holds the views it
shows (a plan, an eval/compare run, an energy slice).
"""

from __future__ import annotations

from shapegrasp.errors import ConfigError

__all__ = ["open_server"]


def open_server(host: str = "127.0.0.1", port: int = 8080):
    """A ``viser.ViserServer`` on ``host:port`` (one-line errors when viser is missing or the port is taken)."""
    try:
        import viser
    except ImportError:
        raise ConfigError("the viewer needs viser: pip install 'shapegrasp[viewer]'") from None
    try:
        return viser.ViserServer(host=host, port=int(port), verbose=False)
    except OSError as e:
        raise ConfigError(f"cannot serve the viewer on {host}:{port}: {e.strerror or e}") from None
