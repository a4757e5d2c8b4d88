"""Seeds for the independent random streams of a run, derived from (seed, rank, ...), and
the generators' states as plain data, for a checkpoint taken inside an epoch."""

from __future__ import annotations

import random
from typing import Any, cast

import numpy as np
import torch as th

# Stream ids that keep the resets of test and evaluation episodes, and the per-epoch
# generators, apart from the training cycles' resets (which use the cycle number).
TEST_STREAM = 1 << 20
SEED_STREAM = 1 << 21
EVAL_STREAM = 1 << 22
CURRICULUM_STREAM = 1 << 23  # the curriculum test's resets (octosweep.trainer)


def stream_seed(seed: int, *stream: int) -> int:
    """A 32-bit seed for one named stream, e.g. ``stream_seed(seed, epoch, cycle)``."""
    return int(np.random.SeedSequence([seed, *stream]).generate_state(1)[0])


def generator_states(rng: np.random.Generator) -> dict[str, Any]:
    """The state of every generator a training epoch draws from: ``rng`` (exploration),
    numpy's global one (SB3's replay sampling), ``random``'s and torch's (TD3's target
    noise, SAC's actions), as ints, lists and tensors (what ``torch.load(weights_only=True)``
    reads back)."""
    legacy = cast(tuple[str, np.ndarray, int, int, float], np.random.get_state(legacy=True))
    name, keys, pos, has_gauss, gauss = legacy
    version, internal, gauss_next = random.getstate()
    return {
        "exploration": rng.bit_generator.state,  # a dict of ints (PCG64's are 128-bit)
        "numpy": {
            "name": name,
            "keys": th.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "gauss": float(gauss),
        },
        "random": {"version": version, "internal": list(internal), "gauss_next": gauss_next},
        "torch": th.get_rng_state(),
    }


def restore_generators(state: dict[str, Any]) -> np.random.Generator:
    """Put the global generators back as :func:`generator_states` found them; returns the
    exploration generator."""
    numpy = state["numpy"]
    keys = numpy["keys"].numpy().astype(np.uint32)
    np.random.set_state((numpy["name"], keys, numpy["pos"], numpy["has_gauss"], numpy["gauss"]))
    saved = state["random"]
    random.setstate((saved["version"], tuple(saved["internal"]), saved["gauss_next"]))
    th.set_rng_state(state["torch"])
    rng = np.random.default_rng()
    rng.bit_generator.state = state["exploration"]  # refuses another kind of bit generator
    return rng
