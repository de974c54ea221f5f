"""`trms view --web` in a real browser, its loopback binding, and its clean shutdown.

The browser is Debian's Chromium, headless, rendering with SwiftShader, driven by playwright
with the system executable (never `playwright install`). Rerun's web viewer draws everything
on a canvas (the DOM holds no text), so the test reads what the viewer shows from the viewer
itself: ``window._handle.viewer_state()``, the encoded state of Rerun's Viewer Control API
(the same state the native viewer test reads through ``rerun.experimental``), whose strings
hold the open recording's store id and every view's name; and a screenshot, whose pixels must
carry the series colours the recording gives x1, x2, the inputs and the beam.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tests.support.components import chromium_executable, require
from tests.support.viewer import pixels_of_colour
from tests.support.waiting import HANG_S, wait_until
from trms_sim import recording as rc
from trms_sim.cli import app
from trms_sim.view import serve_web

ROOT = Path(__file__).resolve().parent.parent
MIN_PIXELS = 60
"""A series counts as drawn when at least this many pixels of the plots carry its colour.

At 1280 x 800 each of x1 and x2 draws about 100 px in its plot (a step and its settling, 2 px
wide); a screenshot taken before the data arrived held 0 px of each."""
MIN_BEAM_PIXELS = 150
"""The beam counts as drawn when at least this many pixels of the Rig view carry its colour."""
RIG_COLUMNS = (0.0, 0.4)
"""The band of the page, as fractions of its width, that holds the blueprint panel and the Rig
view (the recording's blueprint puts the Rig left of the tabs)."""
PLOT_COLUMNS = (0.4, 1.0)
"""The band that holds the tabs' plots: kept apart from the Rig view, whose rotor discs and
thrust arrows are blue and red too."""
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWS = {"Rig", "x1 with r1 [rad]", "u1 [N]", "x2 with r2 [rad]", "u2 [N]", "Provenance"}
"""Views of the recording's blueprint (docs/recordings.md) the page must show."""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A real `trms run` of the step scenario: both axes step (at 2 s and 3 s) and settle."""
    out = tmp_path_factory.mktemp("view")
    res = CliRunner().invoke(
        app,
        ["run", str(ROOT / "experiments" / "paper_step.toml"), "--out", str(out)]
        + ["--controller", "dob_mpc", "--set", "run.duration_s=6.0", "--quiet"],
    )
    assert res.exit_code == 0, res.output
    return out / "paper_step"


def _children(pid: int) -> list[int]:
    """Every live descendant of ``pid``, from /proc."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


class _View:
    """`trms view ... --web` as a real process, as a user starts it from a terminal."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "trms_sim.cli", "view", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        self.lines: list[str] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line)
            if line.startswith("web viewer: "):
                self.url = line.split(": ", 1)[1].strip()
                self.servers = _children(self.proc.pid)
                return
        self.proc.kill()
        raise AssertionError(f"no URL printed: {self.lines} {self.proc.stderr.read()}")

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = HANG_S) -> tuple[int, str]:
        self.proc.send_signal(sig)
        out, _ = self.proc.communicate(timeout=timeout_s)
        return self.proc.returncode, out


def _proto_strings(buf: bytes) -> list[str]:
    """Every UTF-8 string in a protobuf message, walked without its schema (wire format)."""
    out: list[str] = []
    _proto_walk(buf, 0, len(buf), out)
    return out


def _proto_varint(buf: bytes, i: int) -> tuple[int, int]:
    """Return (the varint at byte i, the index after it)."""
    value = shift = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return value, i


_PROTO_FIXED_BYTES = {1: 8, 5: 4}
"""The wire types of fixed size (64- and 32-bit) and their sizes [bytes]."""


def _proto_walk(buf: bytes, start: int, stop: int, out: list[str]) -> bool:
    """Append the strings of buf[start:stop] to out; True if it parses as one message."""
    i = start
    try:
        while i < stop:
            key, i = _proto_varint(buf, i)
            wire = key & 7
            if wire == 0:
                _, i = _proto_varint(buf, i)
            elif wire in _PROTO_FIXED_BYTES:
                i += _PROTO_FIXED_BYTES[wire]
            elif wire == 2:
                n, i = _proto_varint(buf, i)
                if i + n > stop:
                    return False
                if not _proto_walk(buf, i, i + n, out):  # not a sub-message: maybe a string
                    try:
                        out.append(buf[i : i + n].decode())
                    except UnicodeDecodeError:
                        pass
                i += n
            else:
                return False
    except IndexError:
        return False
    return i == stop


@pytest.mark.system_component("chromium")
def test_the_browser_shows_the_recording_its_views_and_its_series(run_dir, tmp_path):
    require("chromium")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="needs the web extra: pip install -e '.[web]'"
    )
    sync_playwright = sync_api.sync_playwright
    from rerun.chunk import RrdReader

    (store,) = RrdReader(run_dir / "dob_mpc.rrd").recordings()
    view = _View(str(run_dir), "--web", "--port", "0", "--grpc-port", "0")
    try:
        assert re.fullmatch(
            r"http://127\.0\.0\.1:\d+/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A\d+%2Fproxy",
            view.url,
        )
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium_executable(), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(view.url)
            # The WebAssembly viewer loads, then streams the recording in from the gRPC server.
            page.wait_for_function("window._handle !== undefined", timeout=240_000)
            deadline = time.monotonic() + 240
            strings: list[str] = []
            while time.monotonic() < deadline:
                strings = _proto_strings(
                    bytes(page.evaluate("Array.from(window._handle.viewer_state())"))
                )
                if VIEWS <= set(strings):
                    break
                time.sleep(2)
            assert VIEWS <= set(strings), f"views on the page: {strings}"
            assert any(store.recording_id in s for s in strings), strings
            # The recording streams in over seconds to minutes (SwiftShader on a shared
            # machine): poll until every series has drawn.
            colours = [rc.BLUE, rc.RED, rc.GREEN]
            counts = [0] * 4
            deadline = time.monotonic() + 240
            while time.monotonic() < deadline:
                png = page.screenshot(timeout=120_000)
                counts = [pixels_of_colour(png, c, columns=PLOT_COLUMNS) for c in colours]
                counts.append(pixels_of_colour(png, rc.BEAM_COLOUR, columns=RIG_COLUMNS))
                if min(counts[:3]) >= MIN_PIXELS and counts[3] >= MIN_BEAM_PIXELS:
                    break
                time.sleep(3)
            (tmp_path / "web_viewer.png").write_bytes(png)  # kept for a failure's diagnosis
            browser.close()
        assert min(counts[:3]) >= MIN_PIXELS and counts[3] >= MIN_BEAM_PIXELS, (
            f"x1, x2, u, beam pixels {counts} ({tmp_path})"
        )
    finally:
        code, out = view.stop()
    assert code == 130 and "stopped the web viewer" in out
    assert view.servers and not any(_alive(p) for p in view.servers)


def _outward_address() -> str | None:
    """This machine's non-loopback IPv4 address, or None (no route; nothing is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: a route lookup, no packet leaves
        except OSError:
            return None
        addr = s.getsockname()[0]
    return None if addr.startswith("127.") else addr


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of the sockets listening on ``port``, from /proc/net/tcp{,6}."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, _, state = line.split()[1:4]
            hex_addr, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                raw = bytes.fromhex(hex_addr)
                if len(raw) == 4:
                    found.add(socket.inet_ntop(socket.AF_INET, raw[::-1]))
                else:
                    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
                    found.add(socket.inet_ntop(socket.AF_INET6, words))
    return found


def _connects(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=2):
            return True
    except OSError:
        return False


def test_the_web_viewer_listens_on_loopback_only_unless_bound_wider(run_dir):
    rrd = [run_dir / "dob_mpc.rrd"]
    outward = _outward_address()
    with serve_web(rrd, port=0, grpc_port=0) as server:
        for port in (server.web_port, server.grpc_port):
            assert _listening_addresses(port) == {"127.0.0.1"}
            assert _connects("127.0.0.1", port)
            if outward is not None:
                assert not _connects(outward, port), f"{outward}:{port} must refuse"
    # The check can fail: bound wider, the same ports answer on the outward address.
    with serve_web(rrd, port=0, grpc_port=0, bind="0.0.0.0") as server:
        for port in (server.web_port, server.grpc_port):
            assert _listening_addresses(port) == {"0.0.0.0"}
            if outward is not None:
                assert _connects(outward, port)
    assert not _connects("127.0.0.1", server.web_port), "the server outlived its block"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_ctrl_c_or_a_kill_or_a_closed_session_stops_the_servers_and_leaves_no_process(run_dir, sig):
    view = _View(str(run_dir), "--web", "--port", "0", "--grpc-port", "0")
    port = int(re.search(r":(\d+)/\?", view.url).group(1))
    assert _connects("127.0.0.1", port)
    assert view.servers, "the viewer runs as a child of trms"
    code, out = view.stop(sig)
    assert code == 130, out  # interrupted, as the README's exit-code table says
    assert "stopped the web viewer (interrupted)" in out
    assert not any(_alive(p) for p in view.servers)
    assert not _connects("127.0.0.1", port)


def test_a_killed_trms_view_takes_its_server_with_it(run_dir):
    view = _View(str(run_dir), "--web", "--port", "0", "--grpc-port", "0")
    view.proc.kill()  # SIGKILL: trms cannot clean up; the kernel tells the viewer to end
    view.proc.wait(HANG_S)
    # The kernel's signal reaches the viewer at once; how soon it has exited is up to the load.
    wait_until(lambda: not any(_alive(p) for p in view.servers), "the viewer's exit")


def test_bad_input_to_trms_view_exits_2_with_one_line(tmp_path, run_dir):
    runner = CliRunner()
    res = runner.invoke(app, ["view", str(tmp_path / "missing")])
    assert res.exit_code == 2
    assert res.output.strip() == f"error: {tmp_path / 'missing'}: no such file or folder"
    empty = tmp_path / "empty"
    empty.mkdir()
    res = runner.invoke(app, ["view", str(empty), "--web"])
    assert res.exit_code == 2 and "no .rrd recordings" in res.output
    assert len(res.output.strip().splitlines()) == 1
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        res = runner.invoke(app, ["view", str(run_dir), "--web", "--port", str(port)])
    assert res.exit_code == 2
    assert f"--port {port}: cannot listen on 127.0.0.1:{port}" in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_a_run_folder_serves_every_recording_in_it(run_dir, tmp_path):
    from trms_sim.view import find_recordings

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.rrd").write_bytes(b"")
    (tmp_path / ".a.partial-1").mkdir()
    (tmp_path / ".a.partial-1" / "y.rrd").write_bytes(b"")
    assert find_recordings([tmp_path]) == [tmp_path / "a" / "x.rrd"]
    assert find_recordings([run_dir]) == [run_dir / "dob_mpc.rrd"]
    assert os.path.samefile(find_recordings([run_dir / "dob_mpc.rrd"])[0], run_dir / "dob_mpc.rrd")
