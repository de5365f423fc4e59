"""docs/study/peers/sweep.toml is sweeps/payload.toml with the peers added (issue 23 item 2): the same
scenario, seed, samples, span and distributions, so that sample i is the same plant and disturbance
in both campaigns (paired).  A change to one of the two files fails here until the other follows."""

from __future__ import annotations

from pathlib import Path

from riapc.experiments import sweep
from riapc.experiments.sweep.spec import base_scenario

ROOT = Path(__file__).resolve().parent.parent


def test_peers_sweep_draws_the_payload_sweeps_samples():
    payload = sweep.load_sweep(ROOT / "sweeps" / "payload.toml")
    peers = sweep.load_sweep(ROOT / "docs" / "study" / "peers" / "sweep.toml")
    for field in ("scenario", "scenario_text", "samples", "seed", "t_start", "t_stop"):
        assert getattr(peers, field) == getattr(payload, field), field
    assert dict(peers.distributions) == dict(payload.distributions)
    assert set(payload.controllers) < set(peers.controllers)  # the paper's three, and the peers beside them
    a, b = base_scenario(payload), base_scenario(peers)
    for i in (0, 1, payload.samples - 1):  # the drawn parameters themselves, not only their description
        assert repr(sweep.sample_parameters(peers, i, b)) == repr(sweep.sample_parameters(payload, i, a)), i
