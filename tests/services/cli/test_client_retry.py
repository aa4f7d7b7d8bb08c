"""The CLI's client and kept-alive connections: one the server closed meanwhile is retried on a fresh one.

A small HTTP/1.1 server on a loopback socket answers each connection's first request (keep-alive) and
closes the connection when the next request arrives on it, without an answer: what a server whose
keep-alive runs out does at the moment the client reuses the connection. Every request must still succeed.
"""

from __future__ import annotations

import json
import socket
import threading

from services.client import KEEPALIVE_SECONDS, Client
from services.settings import Settings

BODY = json.dumps({"status": "ok", "database": {"ok": True}, "queue": {}, "workers": 0, "protocols": 9}).encode()


def test_a_kept_alive_connection_closed_by_the_server_is_retried():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    port = server.getsockname()[1]
    connections = []

    def read_request(conn: socket.socket) -> bool:
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = conn.recv(65536)
            if not chunk:
                return False
            data += chunk
        return True

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            connections.append(conn)
            if read_request(conn):
                conn.sendall(
                    b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nConnection: keep-alive\r\n"
                    b"Content-Length: " + str(len(BODY)).encode() + b"\r\n\r\n" + BODY
                )
            read_request(conn)  # the next request on this connection arrives as the server's keep-alive ends:
            conn.close()  # closed without an answer ("Server disconnected without sending a response")

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        with Client(f"http://127.0.0.1:{port}") as client:
            for _ in range(3):
                assert client.health()["status"] == "ok"
        assert len(connections) == 3  # each request after the first met a closing connection, then a new one
    finally:
        server.close()


def test_the_client_lets_go_of_idle_connections_before_the_server_does():
    assert KEEPALIVE_SECONDS < Settings().keep_alive_seconds
