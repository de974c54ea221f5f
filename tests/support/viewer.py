"""The real Rerun viewer without a window, for the tests and the docs' screenshots.

``tests/test_viewer.py`` and ``tools/generate_viewer.py`` drive it; it is a harness, not part
of the package (so ``trms_sim.recording`` stays the only rerun importer of the product).
"""

from __future__ import annotations

import io
import shutil
import socket
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from PIL import Image

from trms_sim.recording import TIMELINE

__all__ = ["HeadlessViewer", "pixels_of_colour"]


def _viewer_executable() -> str | None:
    """Return the venv's ``rerun`` viewer if ``rerun`` is not on PATH (venv not activated)."""
    if shutil.which("rerun") is not None:
        return None
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else None


def pixels_of_colour(
    png: bytes,
    rgb: tuple[int, int, int],
    tol: int = 40,
    columns: tuple[float, float] = (0.0, 1.0),
) -> int:
    """Count the pixels of a PNG within ``tol`` (sum of absolute channel differences) of rgb.

    ``columns`` keeps only a band of the image, as fractions of its width (left, right).
    """
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    lo, hi = (round(f * a.shape[1]) for f in columns)
    return int((np.abs(a[:, lo:hi] - np.array(rgb)).sum(axis=-1) < tol).sum())


class HeadlessViewer:
    """The real Rerun viewer without a window, driven through ``rerun.Viewer``.

    Rerun's offscreen harness renders with Vulkan (a GPU driver, or Mesa's software lavapipe);
    this opens recordings in it, reports what each view failed to visualise, switches the
    blueprint's tabs and takes screenshots. Used by ``tests/test_viewer.py`` and
    ``tools/generate_viewer.py``. Use as a context manager; the viewer process ends with it.

    Args:
        port: the viewer's gRPC port; None picks a free one.
    """

    def __init__(self, port: int | None = None) -> None:
        if port is None:
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
        exe = _viewer_executable() or shutil.which("rerun")
        # rerun.Viewer (0.46), not the deprecated rerun.experimental.ViewerClient alias of it.
        self.client = rr.Viewer.spawn(
            headless=True, port=port, hide_welcome_screen=True, executable_path=exe
        )

    def __enter__(self) -> HeadlessViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the viewer process."""
        self.client.quit()

    def open(self, path: str | Path, timeout_s: float = 120.0) -> list[Any]:
        """Open (or show again) an ``.rrd``; return its views once it is the one on screen.

        Raises:
            TimeoutError: the viewer did not show the recording's views in time.
        """
        (store_id,) = self.client.open(str(path)).store_ids
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.client.get_state()
            if state.active_recording == store_id and state.views:
                return list(state.views)
            time.sleep(0.2)
        raise TimeoutError(f"{path}: the viewer did not show its views within {timeout_s:g} s")

    def pause_at(self, t_s: float) -> None:
        """Pause the time cursor of the recording on screen at simulated time ``t_s`` [s]."""
        self.client.set_time(TIMELINE, duration=float(t_s), play_state="paused")

    def views(self) -> dict[str, Any]:
        """Return the views on screen by name (each has ``view_id``, ``visible``, ``reports``)."""
        return {v.name: v for v in self.client.get_state().views}

    def show_tab(self, name: str) -> None:
        """Make the tab (container) named ``name`` the active one of the blueprint's Tabs."""
        bp = self.client.get_blueprint().blueprint
        containers = {
            path.lstrip("/"): body["ContainerBlueprint"]
            for path, body in bp.items()
            if "ContainerBlueprint" in body
        }
        target = next(p for p, c in containers.items() if c.get("display_name") == name)
        tabs = next(c for c in containers.values() if c.get("container_kind") == "Tabs")
        tabs["active_tab"] = target
        self.client.set_blueprint(bp, of="recording")

    def screenshot(self, view: str | None = None) -> bytes | None:
        """Return a PNG of the whole viewer, or of the visible view named ``view``.

        None when that view is not on screen (yet): it appears a frame after a blueprint
        change, and it can go between reading the state and taking the shot.
        """
        if view is None:
            return self.client.take_screenshot()
        found = self.views().get(view)
        if found is None or not found.visible:
            return None
        try:
            return self.client.take_screenshot(found.view_id)
        except (ConnectionError, TimeoutError):
            # TimeoutError: the viewer's own wait for the software renderer's frame ran out
            # (beside 8 busy loops, `benchmarks.suite_time --load 8` at 6724083): the view is
            # not drawn yet, which the caller's poll already handles.
            return None

    def wait_drawn(
        self,
        view: str,
        colours: Sequence[tuple[int, int, int]],
        min_pixels: int = 150,
        timeout_s: float = 120.0,
    ) -> list[int]:
        """Poll a view until each colour covers ``min_pixels`` pixels; return the counts.

        Data arrive on demand after a recording opens, so a view fills in over a second or so.
        Whatever is drawn at the deadline is returned (the caller judges it).
        """
        deadline = time.monotonic() + timeout_s
        counts = [0] * len(colours)
        while time.monotonic() < deadline:
            png = self.screenshot(view)
            if png is not None:
                counts = [pixels_of_colour(png, c) for c in colours]
                if min(counts) >= min_pixels:
                    break
            time.sleep(0.5)
        return counts
