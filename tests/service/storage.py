"""Real storage outages for the service tests: a SQLite file on a small tmpfs that a filler
file makes full (and freeing it ends the outage), and a TCP proxy in front of PostgreSQL that
can be stopped (every connection dropped, new ones refused) and started again."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.service.fixtures import free_port

FILL_CHUNK = b"\0" * 65536


class SmallDisk:
    """A tmpfs mounted for the test (needs root, as ``make test`` runs in CI)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.filler = path / "filler"

    def fill(self, leave_bytes: int = 0) -> None:
        """Write the filler until the filesystem is full: "database or disk is full"; then
        give ``leave_bytes`` back (room for small writes, not for a large one)."""
        with self.filler.open("ab") as out:
            try:
                while True:
                    out.write(FILL_CHUNK)
                    out.flush()
            except OSError:
                pass
            with contextlib.suppress(OSError):
                out.close()
        probe = self.path / "probe"
        with pytest.raises(OSError), probe.open("wb") as out:  # really full
            out.write(FILL_CHUNK)
            out.flush()
            os.fsync(out.fileno())
        probe.unlink(missing_ok=True)
        if leave_bytes:
            os.truncate(self.filler, self.filler.stat().st_size - leave_bytes)

    def free(self) -> None:
        """Delete the filler: writes work again."""
        self.filler.unlink()


@contextlib.contextmanager
def small_disk(path: Path, size_mb: int = 64) -> Iterator[SmallDisk]:
    """Mount a ``size_mb`` tmpfs at ``path`` for the block; without the right to mount, the
    test is skipped (failed under ``CI=true``)."""
    path.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs",
                              str(path)], capture_output=True, text=True, check=False)
    if mounted.returncode != 0:
        message = f"cannot mount a tmpfs (needs root): {mounted.stderr.strip()}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    try:
        yield SmallDisk(path)
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


class TcpProxy:
    """Forwards 127.0.0.1:``port`` to ``target``; ``stop()`` drops every connection and
    refuses new ones until ``start()``."""

    def __init__(self, target_host: str, target_port: int) -> None:
        self.target = (target_host, target_port)
        self.port = free_port()
        self._listener: socket.socket | None = None
        self._sockets: set[socket.socket] = set()
        self._lock = threading.Lock()

    def start(self) -> None:
        """Listen (again) on the same port."""
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def stop(self) -> None:
        """Close the listener and every forwarded connection."""
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.shutdown(socket.SHUT_RDWR)
            self._listener.close()
            self._listener = None
        with self._lock:
            sockets, self._sockets = self._sockets, set()
        for sock in sockets:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target, timeout=5)
            except OSError:
                client.close()
                continue
            upstream.settimeout(None)
            with self._lock:
                if self._listener is not listener:  # stopped meanwhile
                    client.close()
                    upstream.close()
                    return
                self._sockets.update((client, upstream))
            for source, sink in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(source, sink), daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        for sock in (source, sink):
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
