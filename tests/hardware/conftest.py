"""Shared fixtures of the hardware tests."""

import contextlib
import http.server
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
