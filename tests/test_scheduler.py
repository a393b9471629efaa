"""Scheduler addresses: refused before anything is written; closed, silent or garbage listeners end in one line, in time."""

from __future__ import annotations

import socket
import struct
import threading
import time

import pytest

from consensus_mj.cli import main
from consensus_mj.core.errors import BadInput, MissingEnvironment
from consensus_mj.sim.scheduler import check_address, connect


@pytest.mark.parametrize("address", ["not a url", "http://127.0.0.1:8786", "tcp://127.0.0.1", "tcp://:8786",
                                     "tcp://127.0.0.1:99999", "tcp://127.0.0.1:8786/path", "tcp://h:1\nx"])
def test_what_is_not_a_scheduler_address_is_bad_input_and_nothing_is_written(address, tmp_path, capsys):
    with pytest.raises(BadInput, match="--scheduler: expected tcp://HOST:PORT"):
        check_address(address)
    out = tmp_path / "sweep"
    code = main(["sweep", "paper-case2-dobc", "--seeds", "1", "--plant", "ideal", "--scheduler", address, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--scheduler" in err
    assert list(tmp_path.iterdir()) == []


def _listener(behaviour: str):
    """A local TCP server that closes, stays silent, or sends what announces 2^62 frames."""
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    stop = threading.Event()

    def serve() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            if behaviour == "garbage":
                conn.sendall(struct.pack("<Q", 2**62) + b"\xff" * 64)
            if behaviour == "close":
                conn.close()
            else:
                stop.wait(30)  # keep it open, silent after what it sent
                conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return f"tcp://127.0.0.1:{port}", stop, server


@pytest.mark.parametrize("behaviour", ["garbage", pytest.param("silent", marks=pytest.mark.slow)])  # silent: waits the timeout
def test_a_listener_that_is_not_dask_ends_in_one_line_within_the_timeout(behaviour):
    pytest.importorskip("distributed")
    address, stop, server = _listener(behaviour)
    started = time.monotonic()
    try:
        with pytest.raises(MissingEnvironment, match=f"--scheduler: .*{address.split('//')[1]}"):
            connect(address, timeout=2.0)
    finally:
        stop.set()
        server.close()
    assert time.monotonic() - started < 2.0 + 2.5


def test_a_closed_port_is_a_missing_environment_at_once():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens there now
    started = time.monotonic()
    with pytest.raises(MissingEnvironment, match="cannot connect"):
        connect(f"tcp://127.0.0.1:{port}", timeout=2.0)
    assert time.monotonic() - started < 2.0


def test_an_unresolvable_host_is_one_line_and_nothing_is_written(tmp_path, capsys):
    pytest.importorskip("distributed")
    out = tmp_path / "sweep"
    code = main(["sweep", "paper-case2-dobc", "--seeds", "1", "--plant", "ideal", "--scheduler",
                 "tcp://no-such-host.invalid:8786", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "cannot connect to tcp://no-such-host.invalid:8786" in err, err
    assert list(tmp_path.iterdir()) == []
