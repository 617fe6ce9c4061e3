"""Shared fixtures of the hardware tests."""

import contextlib
import http.server
import importlib.util
import json
import subprocess
import sys
import threading

import pytest


@pytest.fixture
def box_page():
    """``with box_page(text) as "127.0.0.1:PORT":`` a Net F/T box's web server on loopback,
    serving ``text`` at ``/netftapi2.xml`` (404 elsewhere) until the block ends."""

    @contextlib.contextmanager
    def serve(text: str):
        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                data = text.encode() if self.path == "/netftapi2.xml" else b""
                self.send_response(200 if data else 404)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args):
                pass

        httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        thread = threading.Thread(target=httpd.serve_forever, kwargs=dict(poll_interval=0.05), daemon=True)
        thread.start()
        try:
            yield f"127.0.0.1:{httpd.server_address[1]}"
        finally:
            httpd.shutdown()
            httpd.server_close()
            thread.join(timeout=2)

    return serve


def _demo(out, *extra):
    """``comanip demo --processes --json`` into ``out`` (an MCAP file per arm when the recording
    extra is there); returns its JSON outcome. The agents wait 1 s for a sensor record, not the
    0.1 s default: five processes share the test machine's cores, and one stalled 100-200 ms now
    and then would end a run on a sensor timeout (tests/hardware/test_agent.py tests that
    timeout itself)."""
    mcap = ["--mcap", str(out / "mcap") + "/"] if importlib.util.find_spec("mcap_ros2") else []
    p = subprocess.run([sys.executable, "-m", "comanip.cli", "demo", "--processes", "--json", "--timeout", "30",
                        "--sensor-timeout", "1", "--out", str(out), *mcap, *extra],
                       capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """One short three-process demo (a near goal, at most 400 steps), shared by the tests that
    read its outcome, its logs, its figure and its recordings: ``(out folder, outcome)``."""
    out = tmp_path_factory.mktemp("demo")
    return out, _demo(out, "--set", "leader.goal_um=[10.0, 12.0, 2.0]", "--max-steps", "400")


@pytest.fixture(scope="session")
def killed_demo_run(tmp_path_factory):
    """One three-process demo whose follower is SIGKILLed 0.6 s in, shared likewise."""
    out = tmp_path_factory.mktemp("demo-kill")
    return out, _demo(out, "--kill", "follower", "--kill-after", "0.6")
