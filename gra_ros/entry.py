"""The executables' entry points: the stop handler first (``signals``), then the program's imports."""

from __future__ import annotations

from . import signals


def gra_node() -> int:
    signals.install()
    from .node import main

    return main()


def scene_publisher() -> int:
    signals.install()
    from .tools.scene_publisher import main

    return main()


def render_markers() -> int:
    signals.install()
    from .tools.render_markers import main

    return main()
