"""The gloo group the blockwise and SfM ranks share is torn down for real when they end."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.helpers.launch import free_port

# one rank: the group, then what a block trainer does after it (an Adam step imports
# torch._dynamo), an all-gather, the group destroyed; prints the gloo threads left and ends
# with os._exit, so that threads left behind cannot abort the interpreter's exit
RANK = """
import os, sys
from datetime import timedelta
import torch, torch.distributed as dist
from core.launch import init_gloo
rank = int(sys.argv[1])
if sys.argv[2] == "init_gloo":
    init_gloo(rank, 2, "env://", 60)
else:
    dist.init_process_group("gloo", init_method="env://", rank=rank, world_size=2, timeout=timedelta(seconds=60))
p = torch.nn.Parameter(torch.zeros(3))
opt = torch.optim.Adam([p], lr=0.1)
p.grad = torch.ones(3)
opt.step()
every = [None, None]
dist.all_gather_object(every, {"rank": rank})
assert every == [{"rank": 0}, {"rank": 1}]
dist.destroy_process_group()
names = []
for t in os.listdir("/proc/self/task"):
    try:
        names.append(open(f"/proc/self/task/{t}/comm").read().strip())
    except OSError:  # a thread that ended meanwhile
        pass
print(",".join(sorted(n for n in names if "gloo" in n)), flush=True)
os._exit(0)
"""


def _gloo_threads_left(how: str) -> list[str]:
    env = dict(os.environ, MASTER_ADDR="127.0.0.1", MASTER_PORT=str(free_port()), WORLD_SIZE="2")
    procs = [subprocess.Popen([sys.executable, "-c", RANK, str(r), how], cwd=ROOT, text=True,
                              env=dict(env, RANK=str(r)), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for r in range(2)]
    try:
        outs = [p.communicate(timeout=120) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], "\n".join(e for _, e in outs)
    return [o.strip() for o, _ in outs]


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads the threads from /proc")
def test_destroying_the_group_joins_the_gloo_threads_after_an_optimizer_step():
    """Without ``init_gloo``'s early import of dynamo the threads outlive the group (the
    control: torch keeps the group alive), and one of them may then abort the exit."""
    plain = _gloo_threads_left("plain")
    assert all("pt_gloo_runloop" in t for t in plain), f"torch joins them now ({plain}): init_gloo's import may go"
    assert _gloo_threads_left("init_gloo") == ["", ""]
