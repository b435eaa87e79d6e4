"""Starting ``python -m core`` as torchrun would: real launchers, or the rank variables."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from tests.conftest import ROOT


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(nnodes: int, nproc: int, port: int, args: list[str], new_session: bool = False) -> subprocess.Popen:
    """One real ``torchrun`` launcher (c10d rendezvous on 127.0.0.1:``port``, no restarts);
    ``new_session``: in its own process group (a test may kill it alone)."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", str(nnodes), "--nproc-per-node", str(nproc),
           "--rdzv-backend", "c10d", "--rdzv-endpoint", f"127.0.0.1:{port}", "--max-restarts", "0",
           "-m", "core", *args]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=new_session)


def ranks(args: list[str], world: int, per_rank: dict[int, list[str]] | None = None) -> list[subprocess.Popen]:
    """The processes torchrun would start, without it: same command (``per_rank``: a rank's
    own command in its place, as launchers given different ones), env:// variables."""
    port = free_port()
    procs = []
    for rank in range(world):
        env = dict(os.environ, RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                   MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
        cmd = (per_rank or {}).get(rank, args)
        procs.append(subprocess.Popen([sys.executable, "-m", "core", *cmd], cwd=ROOT, env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    return procs


def two_launchers(args: list[str], stagger_s: float = 0.0) -> list[subprocess.Popen]:
    """Two real launchers of one run (``--nnodes 2``, one process each), each in its own
    process group; the first hosts the c10d store when ``stagger_s`` lets it start first."""
    port, procs = free_port(), []
    for _ in range(2):
        procs.append(torchrun(2, 1, port, args, new_session=True))
        time.sleep(stagger_s)
    return procs


def kill_tree(pid: int) -> None:
    """SIGKILL a launcher and the workers it started (as when its machine is lost)."""
    kids = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout.split()
    for k in [int(k) for k in kids] + [pid]:
        os.kill(k, signal.SIGKILL)
