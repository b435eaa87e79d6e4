"""The consensus round on its own: weighted averaging against a brute-force mean, the
owner weights, and the visibility weights against a direct count."""

from types import SimpleNamespace

import numpy as np
import torch

from core.blocks.consensus import BlockDual, Consensus, ConsensusConfig, flat_shared, resume_conflicts, shared_width
from core.blocks.train import Plan, _copy_weights, _held_rows, _views_seeing
from core.blocks.consensus import Weighting
from core.cameras import Camera, intrinsics
from tests.helpers.scenes import look_at


def random_params(n: int, gen: torch.Generator) -> dict[str, torch.nn.Parameter]:
    shapes = dict(means=(3,), quats=(4,), log_scales=(3,), opacity_logits=(), sh0=(1, 3), shN=(3, 3))
    return {k: torch.nn.Parameter(torch.randn((n,) + s, generator=gen)) for k, s in shapes.items()}


def test_averaging_sets_every_copy_to_the_weighted_mean():
    gen = torch.Generator().manual_seed(0)
    # block 0: 6 Gaussians, rows 1, 3, 4 shared (ids 0, 1, 2); block 1: 5, rows 0, 2 (ids 2, 0)
    params = {0: random_params(6, gen), 1: random_params(5, gen)}
    untouched = {b: {k: v.detach().clone() for k, v in p.items()} for b, p in params.items()}
    duals = {0: BlockDual(torch.tensor([1, 3, 4]), torch.tensor([0, 1, 2]), weight=torch.tensor([1.0, 2.0, 3.0])),
             1: BlockDual(torch.tensor([0, 2]), torch.tensor([2, 0]), weight=torch.tensor([5.0, 0.5]))}
    before = {b: flat_shared(params[b], d.rows).detach().double().numpy() for b, d in duals.items()}
    width = shared_width(params[0])
    cons = Consensus(ConsensusConfig(averaging=True), n_shared=3, width=width, distributed=False)
    cons.round(100, duals, params)
    # brute force, per shared id: Σ w x / Σ w over the blocks holding it
    want = {0: (1.0 * before[0][0] + 0.5 * before[1][1]) / 1.5,
            1: before[0][1],
            2: (3.0 * before[0][2] + 5.0 * before[1][0]) / 8.0}
    for b, d in duals.items():
        got = flat_shared(params[b], d.rows).detach().double().numpy()
        for row, i in enumerate(d.ids.tolist()):
            np.testing.assert_allclose(got[row], want[i], rtol=1e-6, atol=1e-6)
        others = torch.ones(len(params[b]["means"]), dtype=torch.bool)
        others[d.rows] = False
        for k in params[b]:
            torch.testing.assert_close(params[b][k].data[others], untouched[b][k][others], rtol=0, atol=0)
    np.testing.assert_allclose(cons.z_prev.numpy(), np.stack([want[0], want[1], want[2]]), rtol=1e-6, atol=1e-6)
    assert duals[0].penalty(params[0], 1.0).item() == 0.0  # no penalty term with averaging


def test_views_seeing_counts_the_photos_that_hold_a_mean():
    K = intrinsics(60.0, 60.0, 20.0, 15.0)
    up = (0.0, 1.0, 0.0)
    ahead = look_at(np.array([0.0, 0.0, -5.0]), np.zeros(3), up)  # looks at the origin along +z
    behind = look_at(np.array([0.0, 0.0, -30.0]), np.array([0.0, 0.0, -50.0]), up)  # looks away from it
    views = [SimpleNamespace(camera=Camera(40, 30, K, c)) for c in (ahead, ahead, behind)]
    means = torch.tensor([[0.0, 0.0, 0.0],  # in front of both "ahead" photos, inside the image
                          [50.0, 0.0, 0.0],  # in front of them, far outside the image
                          [0.0, 0.0, -40.0]])  # behind the "ahead" photos, in front of the other
    trainer = SimpleNamespace(params=dict(means=means), train_views=views)
    seen = _views_seeing(trainer, torch.tensor([0, 1, 2]))
    np.testing.assert_allclose(seen.numpy(), [2.1, 0.1, 1.1])


def test_owner_weights_pick_the_copy_of_the_block_whose_box_holds_the_gaussian():
    # shared ids 0..3 owned by blocks 1, 0, none, 1
    plan = Plan(None, [], np.zeros(0, int), 4, np.array([1, 0, -1, 1]))
    dual = BlockDual(torch.tensor([5, 6, 7]), torch.tensor([0, 2, 3]))
    w0 = _copy_weights(Weighting.OWNER, plan, 0, None, dual)
    w1 = _copy_weights(Weighting.OWNER, plan, 1, None, dual)
    assert w0.tolist() == [0.0, 1.0, 0.0] and w1.tolist() == [1.0, 1.0, 1.0]  # id 2: no owner, averaged
    assert _copy_weights(Weighting.EQUAL, plan, 0, None, dual) is None


def test_a_block_holds_the_copies_other_blocks_own_from_the_first_round():
    # shared ids 0..3 owned by blocks 1, 0, none, 1; block 0 holds ids 0, 2, 3 at rows 5, 6, 7
    plan = Plan(None, [], np.zeros(0, int), 4, np.array([1, 0, -1, 1]))
    duals = {0: BlockDual(torch.tensor([5, 6, 7]), torch.tensor([0, 2, 3]))}
    def cfg(**kw):
        return SimpleNamespace(consensus=ConsensusConfig(start=5, **{"hold": True, "averaging": True, "halo": False,
                                                                     **kw}))
    rows = _held_rows(cfg(), plan, 0, duals)
    assert rows(4) is None and rows(5).tolist() == [5, 7]  # id 2 has no owner: averaged, trained
    duals[0].rows = torch.tensor([9, 12, 20])  # densification moved them
    assert rows(6).tolist() == [9, 20]
    for other in (dict(hold=False), dict(weighting=Weighting.VIEWS), dict(averaging=False)):
        assert _held_rows(cfg(**other), plan, 0, duals) is None


def test_a_resume_names_the_consensus_settings_that_changed():
    now = ConsensusConfig(averaging=True, halo=False)  # by owner, every 20 steps, from step 0
    cons = Consensus(now, n_shared=2, width=4, distributed=False, start_step=0)
    assert resume_conflicts(cons.state_dict(), now, 0) == []
    admm = ConsensusConfig(averaging=False, halo=False)
    assert resume_conflicts(cons.state_dict(), admm, 500) == ["--consensus-averaging", "--consensus-start 0 (now 500)"]
    # a checkpoint from before the settings were saved tells its method and interval by its rounds
    rounds = lambda rho, steps: dict(rho=rho, z_prev=None, history=[dict(step=s, rho=rho) for s in steps])  # noqa: E731
    assert resume_conflicts(rounds(0.01, [50, 100, 150]), now, 0) == [
        "--no-consensus-averaging", "--consensus-interval 50 (now 20)"]
    held = ConsensusConfig(averaging=True, hold=True, halo=False)
    assert resume_conflicts(rounds(0.0, [20, 40, 60]), now, 0) == []
    assert resume_conflicts(rounds(0.0, [20, 40, 60]), held, 0) == ["--no-consensus-hold"]  # trained, not held
    # hold came after the settings were saved: a saved config without it held nothing
    unheld = cons.state_dict()
    unheld["config"] = {k: v for k, v in unheld["config"].items() if k != "hold"}
    assert resume_conflicts(unheld, now, 0) == []
    assert resume_conflicts(unheld, held, 0) == ["--no-consensus-hold"]
    saved_held = Consensus(held, n_shared=2, width=4, distributed=False, start_step=0).state_dict()
    assert resume_conflicts(saved_held, now, 0) == ["--consensus-hold"]
    views = ConsensusConfig(averaging=True, weighting=Weighting.VIEWS, halo=False)  # every change named at once
    assert resume_conflicts(saved_held, views, 0) == ["--consensus-weighting owner (now views)", "--consensus-hold"]
    saved_views = Consensus(ConsensusConfig(averaging=True, weighting=Weighting.VIEWS, hold=True, halo=False),
                            n_shared=2, width=4, distributed=False, start_step=0).state_dict()
    assert resume_conflicts(saved_views, views, 0) == []  # hold acts on averaging by owner only
    admm_views = Consensus(ConsensusConfig(averaging=False, weighting=Weighting.VIEWS, halo=False),
                           n_shared=2, width=4, distributed=False, start_step=500).state_dict()
    assert resume_conflicts(admm_views, admm, 500) == []  # ADMM read no weighting: it binds nothing
    assert resume_conflicts(rounds(0.01, []), now, 0) == []  # no round yet: nothing carries over
    assert resume_conflicts({**cons.state_dict(), "n_shared": 0}, admm, 500) == []  # nothing is shared
    # halo: nothing is shared, but its held rows are in the checkpoint: the method and the
    # exchange's interval must stay, the rest does nothing
    halo = ConsensusConfig(halo=True)  # as train.resolve_consensus decides it (or --consensus-halo)
    saved_halo = Consensus(halo, n_shared=0, width=4, distributed=False, start_step=0).state_dict()
    assert resume_conflicts(saved_halo, halo, 0) == []
    assert resume_conflicts(saved_halo, ConsensusConfig(halo=True, averaging=False), 500) == []
    assert resume_conflicts(saved_halo, ConsensusConfig(halo=True, interval=5), 0) == [
        "--consensus-interval 20 (now 5)"]
    assert resume_conflicts(saved_halo, now, 0) == ["--consensus-halo"]
    assert resume_conflicts({**cons.state_dict(), "n_shared": 0}, halo, 0) == ["--no-consensus-halo"]
    assert resume_conflicts(rounds(0.01, [50, 100]), halo, 0) == [  # from before halo: all it would need
        "--no-consensus-halo", "--consensus-interval 50 (now 20)"]
    assert resume_conflicts(cons.state_dict(), halo, 500) == [  # averaging, the default of 2026-12-22
        "--no-consensus-halo", "--consensus-averaging", "--consensus-start 0 (now 500)"]
