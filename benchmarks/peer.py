"""Against the plain peers: time to solve with octosweep, and with what a user would write
without it (rl-baselines3-zoo's agents for goal envs, each + HerReplayBuffer and
``model.learn``), side by side.

Run ``python -m benchmarks.peer`` (``--tasks``, ``--seeds``, ``--peers``, ``--threshold``,
``--budget``, ``--epochs``, ``--ours`` or ``--variant``, ``--parallel``, ``--smoke``, ``--out``,
``--page``). For every task and seed, each variant of ours once (``--variant NAME OVERRIDE ...``,
repeated; or one, ``ours``, of ``--ours OVERRIDE ...``) and each of ``--peers`` (default: all of
PEERS) once:

* **peers**: ``<Algo>("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, ...)`` on
  ``gym.make(task.id, max_episode_steps=task.max_episode_steps, **env_kwargs(cfg))``, with the
  kwargs octosweep's own runs use (``task_config(task)``: ``compose("task=<task>", "goal_frame=absolute")``), one
  torch thread, at rl-baselines3-zoo's settings for goal envs (PEERS below):

  - ``td3``: stable-baselines3's TD3. From hyperparams/her.yml, TD3 "her paper" (parking-v0,
    commented entry, before SB3 1.1) and FetchReach-v1: MlpPolicy (now MultiInputPolicy),
    n_sampled_goal=4, goal_selection_strategy future, buffer_size 1e6, batch_size 256, gamma
    0.95, learning_rate 1e-3, normal action noise std 0.2, net_arch [256, 256, 256],
    learning_starts 1000 (FetchReach); tau 0.05 from the HER entries of today's
    hyperparams/tqc.yml (FetchPush-v1 &her-defaults) and her.yml; train_freq=1 and
    gradient_steps=1 are SB3's and rl-zoo's defaults (those entries leave them unset): one
    update per env step.
  - ``tqc_reach``: sb3-contrib's TQC at hyperparams/tqc.yml's FetchReach-v1: buffer_size 1e6,
    ent_coef 'auto', batch_size 256, gamma 0.95, learning_rate 1e-3, learning_starts 1000, HER
    future with n_sampled_goal 4, net_arch [64, 64], n_critics 1; tau, train_freq and
    gradient_steps TQC's defaults (0.005, 1, 1).
  - ``tqc_push``: TQC at tqc.yml's FetchPush-v1 (&her-defaults, which FetchSlide and
    FetchPickAndPlace share): buffer_size 1e6, batch_size 2048, gamma 0.95, learning_rate 1e-3,
    tau 0.05, HER future with n_sampled_goal 4, net_arch [512, 512, 512], n_critics 2; the
    others TQC's defaults, of which learning_starts 100 and ent_coef 'auto' matter.

  TD3 explores with Gaussian action noise, TQC through its own entropy (``ent_coef='auto'``
  tunes it towards TQC's target entropy), with no action noise. No observation normalization
  (FetchReach's ``normalize: True``, in her.yml and tqc.yml): the octree envs' observations and
  goals are bounded boxes already. A learning_starts below the task's horizon (tqc_push's 100
  on 200-step tasks) is raised to it: SB3's HerReplayBuffer cannot sample before an episode
  has ended. An SB3 callback evaluates the deterministic policy every ``--eval-every`` env
  steps on ``--eval-episodes`` episodes of a separate eval env (seeded once with seed + 10000)
  and stops ``learn`` as soon as test success >= threshold. Time to solve: wall and CPU
  seconds of training and its evaluations together, as on our side, whose epochs end in test
  rollouts (the evaluations' share of the wall seconds is recorded as ``eval_s``), the model's
  updates (``model._n_updates``) and env steps (``model.num_timesteps``) at that point; null
  when not solved within ``--budget`` env steps.
* **ours**: the app as a user would run it, ``python -m octosweep task=<task>
  goal_frame=absolute seed=<s> <the variant's overrides> stop.threshold=<threshold> epochs=<--epochs>
  hydra.run.dir=<scratch>`` with the task's default protocol, read from its ``result.json``'s
  ``solved`` (the app's wall seconds include its per-epoch test rollouts).

Runs go in waves of ``--parallel`` (default 2), task by task and seed by seed, our variants
then each peer, so that every run shares the machine with one other. Per task and side, the
median [IQR] over seeds of wall and CPU seconds, updates and env steps to solve, and the
solved count: a run not solved counts as slower than any solved one, and a quantile that
falls on (or between) unsolved runs is null.
Prints the table and writes ``reports/bench/peer.json`` with every run, the settings and the
machine (cpu count, platform, load average before and after); ``--page DIR`` also writes the
tables as ``DIR/README.md``, a results page, which names each variant that flies another env
than the peers (``collision=slide``: ``env_changes``) and leaves it out of the best of ours
against the best peer. Each run is appended to ``<out>.runs.jsonl`` as
it ends, with the settings of its side (a peer's values and budget, or a variant's
overrides and epochs), so the same command again (after a kill, or with more tasks, seeds,
peers or variants) runs only what is missing, invocations of other tasks, seeds or sides may
share one ``--out`` at once, and a run is used again only where its side's settings are
still the same: a new variant, or a peer changed, leaves every other side's runs in use.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import json
import multiprocessing
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from analysis.stats import solved_quantile
from octosweep.provenance import source_commit

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "reports" / "bench" / "peer.json"
TASKS = ["empty_randomized", "wall_near"]
SEEDS = [0, 1, 2]
OURS = ["agent=her_td3"]
# Added to the app's overrides unless --ours sets the key: what is trained stays the same.
OURS_FIXED = ["evaluate=false", "progress_bar=false"]
METRICS = ("wall_s", "cpu_s", "updates", "env_steps")

# Each algo: the module its class is in (the package whose version the page gives), the class.
ALGOS = {"td3": ("stable_baselines3", "TD3"), "tqc": ("sb3_contrib", "TQC")}
# rl-baselines3-zoo's HER for goal envs, the same in every entry below.
HER_FUTURE = {"n_sampled_goal": 4, "goal_selection_strategy": "future"}

# The peers: rl-baselines3-zoo's settings for goal envs (the module docstring says which entry
# gave which). ``hyperparams`` go to the algo's constructor as they are; the keys they leave
# out are the algo's defaults. ``action_noise_std``: Gaussian action noise, or None for none.
PEERS: dict[str, dict[str, Any]] = {
    # hyperparams/her.yml, TD3 "her paper" (parking-v0) and FetchReach-v1; tau from the HER
    # entries of hyperparams/tqc.yml and her.yml.
    "td3": {
        "algo": "td3",
        "zoo": "hyperparams/her.yml TD3 parking-v0 and FetchReach-v1",
        "action_noise_std": 0.2,
        "hyperparams": {
            "learning_rate": 1e-3,
            "buffer_size": 1_000_000,
            "learning_starts": 1000,
            "batch_size": 256,
            "tau": 0.05,
            "gamma": 0.95,
            "train_freq": 1,
            "gradient_steps": 1,
            "replay_buffer_kwargs": HER_FUTURE,
            "policy_kwargs": {"net_arch": [256, 256, 256]},
        },
    },
    # hyperparams/tqc.yml, FetchReach-v1 (its normalize: True left out, as for td3).
    "tqc_reach": {
        "algo": "tqc",
        "zoo": "hyperparams/tqc.yml FetchReach-v1",
        "action_noise_std": None,  # TQC explores through its entropy
        "hyperparams": {
            "learning_rate": 1e-3,
            "buffer_size": 1_000_000,
            "learning_starts": 1000,
            "batch_size": 256,
            "gamma": 0.95,
            "ent_coef": "auto",
            "replay_buffer_kwargs": HER_FUTURE,
            "policy_kwargs": {"net_arch": [64, 64], "n_critics": 1},
        },
    },
    # hyperparams/tqc.yml, FetchPush-v1 (&her-defaults). It leaves learning_starts and ent_coef
    # unset: TQC's defaults, written out because they matter (and so that runs record them).
    "tqc_push": {
        "algo": "tqc",
        "zoo": "hyperparams/tqc.yml FetchPush-v1",
        "action_noise_std": None,
        "hyperparams": {
            "learning_rate": 1e-3,
            "buffer_size": 1_000_000,
            "learning_starts": 100,
            "batch_size": 2048,
            "tau": 0.05,
            "gamma": 0.95,
            "ent_coef": "auto",
            "replay_buffer_kwargs": HER_FUTURE,
            "policy_kwargs": {"net_arch": [512, 512, 512], "n_critics": 2},
        },
    },
}
EVAL_SEED_OFFSET = 10_000

# --smoke: a tiny budget on both sides, one seed, in reports/bench/smoke/: checks that it runs.
# SB3 samples only once an episode has ended: the peers train from step T + 1 of T + 200.
SMOKE_PEER = {"eval_every": 200, "eval_episodes": 2}
SMOKE_PEER_STEPS = 200
# tqc_push's batch of 2048 through 3 x 512 networks, twice, would turn the smoke's seconds into minutes.
SMOKE_PUSH = {"batch_size": 64, "policy_kwargs": {"net_arch": [64, 64], "n_critics": 2}}
SMOKE_PEERS = {"tqc_push": SMOKE_PUSH}


def smoke_budget(task: str) -> dict:
    """--smoke's peer budget for ``task``: its first episode, then a few updates."""
    from octosweep.config import compose

    horizon = compose(f"task={task}").task.max_episode_steps
    return {"budget": horizon + SMOKE_PEER_STEPS, "learning_starts": horizon + 1}


SMOKE_OURS = ["protocol.n_cycles=1", "protocol.n_batches=2", "protocol.n_test_rollouts=2", "agent.hidden_size=16"]


def peers_as_run(hyperparams: dict[str, dict]) -> dict[str, dict]:
    """PEERS with ``hyperparams[name]`` in place of each peer's own (--smoke's, say)."""
    return {
        name: {**peer, "hyperparams": {**peer["hyperparams"], **hyperparams.get(name, {})}}
        for name, peer in PEERS.items()
    }


def algorithm(algo: str) -> type:
    """The class of ``algo`` (ALGOS), imported only when it runs: td3 needs no sb3-contrib."""
    module, name = ALGOS[algo]
    return getattr(importlib.import_module(module), name)


def library(algo: str) -> str:
    """The package that ``algo`` comes from, with its version, as the page names it."""
    module = importlib.import_module(ALGOS[algo][0])
    return f"{module.__name__.replace('_', '-')} {module.__version__}"


def task_config(task: str, *overrides: str):
    """The app's config of ``task`` in the absolute goal frame: with no ``overrides``, the one
    the peers' env is made from."""
    from octosweep.config import compose

    return compose(f"task={task}", "goal_frame=absolute", *overrides)


def make_env(task: str):
    """The task's env, made with exactly the kwargs octosweep's runs use."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the octree/ ids)
    from octosweep.environment import env_kwargs

    cfg = task_config(task)
    env = gym.make(cfg.task.id, max_episode_steps=cfg.task.max_episode_steps, **env_kwargs(cfg))
    if env.observation_space["observation"].shape == (0,):
        # WallBlind in the absolute frame observes nothing but its goals, and SB3's predict
        # cannot reshape a zero-size key: one constant 0 stands in, which tells the agent nothing.
        space = gym.spaces.Dict(
            {**env.observation_space.spaces, "observation": gym.spaces.Box(0.0, 0.0, (1,), np.float32)}
        )
        env = gym.wrappers.TransformObservation(env, lambda obs: {**obs, "observation": np.zeros(1, np.float32)}, space)
    return env


def env_changes(tasks: list[str], variants: dict[str, list[str]]) -> dict[str, dict[str, list]]:
    """Per variant that flies another env than the peers (``make_env``'s), the env kwargs it
    changes on the first task where it does, as ``{key: [the peers' value, the variant's]}``:
    ``collision=slide``, say, is a lever of ours but not the peers' task."""
    from octosweep.environment import env_kwargs

    changes: dict[str, dict[str, list]] = {}
    for task in tasks:
        peers = env_kwargs(task_config(task))
        for name, overrides in variants.items():
            ours = env_kwargs(task_config(task, *overrides))
            keys = sorted(key for key in {*peers, *ours} if peers.get(key) != ours.get(key))
            changed = {key: [peers.get(key), ours.get(key)] for key in keys}
            if changed and name not in changes:
                changes[name] = changed
    return changes


def solve_callback(
    eval_env, eval_every: int, eval_episodes: int, threshold: float, eval_seed: int, max_cpu_s: float | None = None
):
    """An SB3 callback: every ``eval_every`` env steps the test success of the deterministic
    policy; stops ``learn`` once it reaches ``threshold``, or once training has spent
    ``max_cpu_s`` CPU seconds. Times training with its evaluations, and the evaluations alone."""
    from stable_baselines3.common.callbacks import BaseCallback

    class SolveCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.curve: list[dict] = []
            self.solved: dict | None = None
            self.eval_s = 0.0
            self.start = self.cpu_start = 0.0
            self.seeded = False
            self.capped = False

        def _on_training_start(self) -> None:
            self.start, self.cpu_start = time.perf_counter(), time.process_time()

        def elapsed_s(self) -> float:
            return time.perf_counter() - self.start

        def cpu_s(self) -> float:
            """This process's CPU seconds since training began (one torch thread: the run's own)."""
            return time.process_time() - self.cpu_start

        def _on_step(self) -> bool:
            if max_cpu_s is not None and self.cpu_s() > max_cpu_s:
                self.capped = True
                return False
            if self.num_timesteps % eval_every:
                return True
            point = {"env_steps": int(self.num_timesteps), "updates": int(self.model._n_updates)}
            began = time.perf_counter()
            point["test_success"] = self.evaluate()
            self.eval_s += time.perf_counter() - began
            point["wall_s"], point["eval_s"] = round(self.elapsed_s(), 3), round(self.eval_s, 3)
            point["cpu_s"] = round(self.cpu_s(), 3)
            self.curve.append(point)
            if point["test_success"] >= threshold:
                self.solved = point
                return False
            return True

        def evaluate(self) -> float:
            successes = 0
            for _ in range(eval_episodes):
                obs, _ = eval_env.reset(seed=None if self.seeded else eval_seed)
                self.seeded = True
                done, info = False, {}
                while not done:
                    action, _ = self.model.predict(obs, deterministic=True)
                    obs, _, terminated, truncated, info = eval_env.step(action)
                    done = terminated or truncated
                successes += bool(info.get("is_success", False))
            return successes / eval_episodes

    return SolveCallback()


def peer_run(
    peer: str,
    task: str,
    seed: int,
    threshold: float = 0.9,
    budget: int = 30_000,
    eval_every: int = 1000,
    eval_episodes: int = 10,
    max_cpu_s: float | None = None,
    **hyperparams: Any,
) -> dict:
    """Train the peer ``peer`` (PEERS: its algo + HerReplayBuffer) with ``model.learn`` until
    solved or ``budget`` env steps; ``hyperparams`` replace its own (e.g. ``learning_starts``)."""
    import torch
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    spec = PEERS[peer]
    settings = {**spec["hyperparams"], **hyperparams}
    env, eval_env = make_env(task), make_env(task)
    # HerReplayBuffer cannot sample before an episode has ended: the first update waits for it.
    settings["learning_starts"] = max(settings["learning_starts"], env.spec.max_episode_steps)
    n_actions, noise_std = env.action_space.shape[0], spec["action_noise_std"]
    noise = None if noise_std is None else NormalActionNoise(np.zeros(n_actions), noise_std * np.ones(n_actions))
    model = algorithm(spec["algo"])(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        seed=seed,
        verbose=0,
        action_noise=noise,
        **copy.deepcopy(settings),  # SB3 writes into policy_kwargs (use_sde): PEERS stays as it is
    )
    callback = solve_callback(eval_env, eval_every, eval_episodes, threshold, seed + EVAL_SEED_OFFSET, max_cpu_s)
    model.learn(total_timesteps=budget, callback=callback)
    wall, cpu = callback.elapsed_s(), callback.cpu_s()
    env.close()
    eval_env.close()
    solved = callback.solved or {}
    return {
        "side": peer,
        "task": task,
        "seed": seed,
        "budget_env_steps": budget,
        "max_cpu_s": max_cpu_s,
        "stopped_at_cpu_cap": callback.capped,
        "solved": {"threshold": threshold, **{k: solved.get(k) for k in (*METRICS, "eval_s")}},
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "eval_s": round(callback.eval_s, 3),
        "env_steps": int(model.num_timesteps),
        "updates": int(model._n_updates),
        "final_test_success": callback.curve[-1]["test_success"] if callback.curve else None,
        "curve": callback.curve,
        "settings": {
            "algo": spec["algo"],
            **settings,
            "action_noise_std": noise_std,
            "eval_every": eval_every,
            "eval_episodes": eval_episodes,
        },
    }


def read_result(result: dict) -> dict:
    """The time to solve (and the totals) in one result.json of the app."""
    if "solved" not in result:
        raise KeyError("result.json has no 'solved': the app predates stop-when-solved")
    solved = result["solved"]
    return {
        "solved": {
            "threshold": solved["threshold"],
            "patience": solved.get("patience"),
            "epoch": solved["epoch"],
            **{k: solved[k] for k in METRICS},
        },
        "epochs": result["epochs"],
        "wall_s": result["wall_s"],
        "env_steps": result["env_steps"],
        "updates": result["updates"],
        "final_test_success": result["final_test_success"],
    }


def ours_overrides(task: str, seed: int, threshold: float, epochs: int, ours: list[str]) -> list[str]:
    keys = {o.split("=", 1)[0].lstrip("+~") for o in ours}
    fixed = [o for o in OURS_FIXED if o.split("=", 1)[0] not in keys]
    return [
        f"task={task}",
        "goal_frame=absolute",
        f"seed={seed}",
        *ours,
        f"stop.threshold={threshold}",
        f"epochs={epochs}",
        *fixed,
    ]


def ours_run(side: str, task: str, seed: int, threshold: float, epochs: int, ours: list[str]) -> dict:
    """One run of the app (the variant ``side``) in a scratch directory; an app that fails
    gives a record with its error."""
    overrides = ours_overrides(task, seed, threshold, epochs, ours)
    record: dict[str, Any] = {"side": side, "task": task, "seed": seed, "overrides": overrides}
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        proc = subprocess.run(
            [sys.executable, "-m", "octosweep", *overrides, f"hydra.run.dir={run_dir}"],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
        )
        try:
            if proc.returncode != 0:
                raise RuntimeError(f"the app failed ({proc.returncode}): {proc.stderr.strip()[-1500:]}")
            record.update(read_result(json.loads((run_dir / "result.json").read_text())))
        except (RuntimeError, KeyError, OSError) as error:
            record.update(failed(threshold, str(error)))
    return record


def failed(threshold: float, error: str) -> dict:
    """What a run that failed records: its error, and never solved."""
    return {"error": error, "solved": {"threshold": threshold, "epoch": None, **dict.fromkeys(METRICS)}}


def summarize(records: list[dict]) -> dict:
    """Median [q1, q3] over the runs of each time-to-solve metric, and the solved count."""
    summary: dict[str, Any] = {
        "runs": len(records),
        "solved": sum(r["solved"]["env_steps"] is not None for r in records),
    }
    for metric in METRICS:
        values = [r["solved"][metric] for r in records]
        summary[metric] = {
            "median": solved_quantile(values, 0.5),
            "q1": solved_quantile(values, 0.25),
            "q3": solved_quantile(values, 0.75),
        }
    return summary


def _number(v: float | None) -> str:
    return "-" if v is None else f"{v:,.0f}" if v >= 100 else f"{v:.1f}"


def cell(stat: dict) -> str:
    """A median [q1, q3] stat as text, '-' where unsolved."""
    return f"{_number(stat['median'])} [{_number(stat['q1'])}, {_number(stat['q3'])}]"


def table(summaries: dict[str, dict[str, dict]]) -> str:
    """Each task's time to solve as text, a column per side (in the summaries' order)."""
    sides = list(next(iter(summaries.values()), {}))
    lines = [f"{'task':<18} {'metric':<10}" + "".join(f" {side:>26}" for side in sides)]
    for task, summary in summaries.items():
        for metric in METRICS:
            lines.append(f"{task:<18} {metric:<10}" + "".join(f" {cell(summary[s][metric]):>26}" for s in sides))
        solved = "".join(f" {summary[s]['solved']:>24}/{summary[s]['runs']}" for s in sides)
        lines.append(f"{task:<18} {'solved':<10}{solved}")
    return "\n".join(lines)


def run_line(record: dict) -> str:
    s = record["solved"]
    if "error" in record:
        outcome = f"ERROR {record['error'][:300]}"
    elif s["env_steps"] is None:
        outcome = (
            f"not solved in {record['env_steps']} env steps, {record['wall_s']:.0f} s "
            f"(final test success {record['final_test_success']}"
            + (f"; stopped at the {record['max_cpu_s']:g} CPU s cap)" if record.get("stopped_at_cpu_cap") else ")")
        )
    else:
        outcome = f"solved in {s['wall_s']:.1f} s, {s['updates']} updates, {s['env_steps']} env steps"
    return f"{record['task']:<18} seed {record['seed']} {record['side']:<9} {outcome}"


def run_job(job: tuple[str, dict]) -> dict:
    """One run: ``job`` is its side (a variant of ours, or a peer's name) and the run's kwargs
    (ours: with the app's overrides under "ours")."""
    side, kwargs = job
    if "ours" in kwargs:
        return ours_run(side, **kwargs)
    try:
        return peer_run(side, **kwargs)
    except Exception as error:  # one failed run is reported with the others, not the end of them all
        record = {"side": side, "task": kwargs["task"], "seed": kwargs["seed"]}
        return record | failed(kwargs["threshold"], f"{type(error).__name__}: {error}")


def side_settings(
    threshold: float, peer_budget: dict, peers: dict[str, dict], epochs: int, variants: dict[str, list[str]]
) -> dict[str, dict]:
    """What makes each side's runs what they are: a run in the log is used again only under
    the same settings of its own side, so that a new variant of ours, or a peer changed, leaves
    every other side's runs in use."""
    settings = {
        name: {"threshold": threshold, "peer_budget": peer_budget, "peer": peer} for name, peer in peers.items()
    }
    return settings | {
        name: {"threshold": threshold, "epochs": epochs, "overrides": overrides} for name, overrides in variants.items()
    }


def load_finished(path: Path, settings: dict[str, dict]) -> tuple[list[dict], int]:
    """The runs earlier invocations finished (``path``: a run a line, each with its side's
    settings) whose side has ``settings[side]`` now, and how many others the log holds (of
    other settings, or an app that failed, which runs again)."""
    if not path.exists():
        return [], 0
    records, others = [], 0
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # the line a kill cut short
            others += 1
            continue
        side = record.get("side")
        if side in settings and record.get("side_settings") == settings[side] and "error" not in record:
            records.append(record)
        else:
            others += 1
    return records, others


def append_finished(path: Path, record: dict) -> None:
    """One finished run (with its ``side_settings``) onto ``path``, under a lock: invocations
    with other tasks, seeds or sides may share one log and run at once."""
    import fcntl

    with path.open("a") as log:
        fcntl.flock(log, fcntl.LOCK_EX)
        log.write(json.dumps(record) + "\n")


def _count(v: int | str) -> str:
    return f"{v:,}" if isinstance(v, int) else v


def _provenance(report: dict) -> str:
    """Which runs this invocation made, and how loaded the machine was at the runs' ends."""
    runs, fresh = report["runs"], report["ran_now"]
    text = f"This invocation ran {fresh} of the {len(runs)} runs, {report['parallel']} at once"
    if fresh < len(runs):
        text += "; the others were read from the runs log, where earlier invocations with the same settings left them"
    loads = [r["load_average"] for r in runs if "load_average" in r]
    if loads:
        text += f". Load average (1 min) at a run's end: {min(loads):.2f} to {max(loads):.2f}"
        if len(loads) < len(runs):
            text += f" ({len(loads)} of {len(runs)} runs recorded it)"
    return text + "."


def _peer_settings(name: str, peer: dict) -> str:
    """One peer's line of the page's settings: what it is, and the values it runs with."""
    h, cls = peer["hyperparams"], ALGOS[peer["algo"]][1]
    policy, noise = h["policy_kwargs"], peer["action_noise_std"]
    critics = f", n_critics {policy['n_critics']}" if "n_critics" in policy else ""
    extra = "".join(f", {key} {h[key]}" for key in ("tau", "ent_coef") if key in h)
    explore = "no action noise" if noise is None else f"Gaussian action noise std {noise}"
    return (
        f"- Peer `{name}`: {peer['library']} `{cls}` + `HerReplayBuffer` + `model.learn`, rl-baselines3-zoo's "
        f"{peer['zoo']} (benchmarks/peer.py, PEERS): one update per env step after {_count(h['learning_starts'])} "
        f"steps, batch {h['batch_size']}, {' x '.join(map(str, policy['net_arch']))} networks{critics}, "
        f"learning rate {h['learning_rate']}, gamma {h['gamma']}{extra}, HER future k = "
        f"{h['replay_buffer_kwargs']['n_sampled_goal']}, {explore}; the other keys {cls}'s defaults."
    )


# The page's tables, one per metric: (heading, metric or None for the solved count, what it is).
PAGE_TABLES = (
    ("Solved seeds", None, "runs whose test success reached the threshold"),
    ("Updates to solve", "updates", "gradient updates when first solved"),
    ("Env steps to solve", "env_steps", "env steps when first solved, evaluations not counted"),
    ("CPU seconds to solve", "cpu_s", "the run's CPU seconds when first solved, evaluations included"),
    ("Wall seconds to solve", "wall_s", "wall seconds when first solved, evaluations included"),
)


def best(summary: dict[str, dict], sides: list[str], metric: str) -> tuple[str, float] | None:
    """The side of ``sides`` with the lowest median ``metric``, and that median; None where
    every side's median is unsolved."""
    medians = {side: summary[side][metric]["median"] for side in sides}
    solved = {side: value for side, value in medians.items() if value is not None}
    if not solved:
        return None
    side = min(solved, key=solved.__getitem__)
    return side, solved[side]


def ratio(summary: dict[str, dict], ours: list[str], peers: list[str], metric: str) -> str:
    """The best peer's median ``metric`` over the best of ours, naming both; '-' where every
    median of either is unsolved."""
    mine, theirs = best(summary, ours, metric), best(summary, peers, metric)
    if mine is None or theirs is None:
        return "-"
    return f"{theirs[1] / mine[1]:.1f}x ({theirs[0]} / {mine[0]})"


def _cell(summary: dict, metric: str | None) -> str:
    """One side's cell of a page table: its solved count, or ``metric``'s median [IQR]."""
    return f"{summary['solved']} / {summary['runs']}" if metric is None else cell(summary[metric])


def _final_success(records: list[dict]) -> str:
    values = [r["final_test_success"] for r in records if r.get("final_test_success") is not None]
    return f"{np.median(values):.2f}" if values else "-"


def _env_change(changed: dict[str, list]) -> str:
    return ", ".join(f"{key} {ours} (the peers': {peers})" for key, (peers, ours) in changed.items())


def _table(heading: str, what: str, sides: list[str], rows: dict[str, list[str]]) -> list[str]:
    return [
        f"## {heading}",
        "",
        what,
        "",
        "| task | " + " | ".join(sides) + " |",
        "|---" * (1 + len(sides)) + "|",
        *(f"| {task} | {' | '.join(cells)} |" for task, cells in rows.items()),
        "",
    ]


def page(report: dict, command: str) -> str:
    """The report as a results page: how it was made, then each metric's table, side by side."""
    peers, budget, ours = report["peers"], report["peer_budget"], report["ours"]
    variants = list(ours["variants"])
    sides = [*variants, *peers]
    changes = ours.get("env_changes", {})
    same_env = [name for name in variants if name not in changes]
    commits = sorted({r["commit"] for r in report["runs"] if r.get("commit")}) or ["not recorded"]
    lines = [
        "# Results: octosweep against the plain SB3 peers",
        "",
        "Generated by `python -m benchmarks.peer --page`; do not edit by hand.",
        "",
        f"- Command: `{command}`",
        *(_peer_settings(name, peer) for name, peer in peers.items()),
        f"- Every peer: test success of the deterministic policy every {_count(budget['eval_every'])} env steps on "
        f"{budget['eval_episodes']} episodes; at most {_count(budget['budget'])} env steps"
        + (f" or {budget['max_cpu_s']:,.0f} CPU seconds" if budget.get("max_cpu_s") else "")
        + "; learning_starts at least "
        "the task's horizon (SB3's `HerReplayBuffer` samples only episodes that have ended).",
        *(
            f"- Ours `{name}`: `python -m octosweep task=<task> goal_frame=absolute seed=<seed> "
            f"{' '.join(overrides)} stop.threshold={report['threshold']} epochs={ours['epochs']}`"
            + (f"; not the peers' env: {_env_change(changes[name])}" if name in changes else "")
            for name, overrides in ours["variants"].items()
        ),
        "- Ours, every variant: the task's protocol otherwise; solved at the first epoch whose test success reaches "
        "the threshold (`stop.patience` epochs in a row); updates and env steps are counted at epochs' ends.",
        f"- Seeds {', '.join(map(str, report['seeds']))}; solved means test success >= {report['threshold']}. "
        f"{report['cpu_count']} CPUs ({report['platform']}). {_provenance(report)}",
        f"- Runs made at commit {', '.join(commits)}; page written "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "Median [25th, 75th percentile] over seeds; a run not solved counts as slower than every solved one, "
        "and a quantile that falls on unsolved runs shows '-'.",
        "",
    ]
    summaries = report["summary"]
    for heading, metric, what in PAGE_TABLES:
        rows = {task: [_cell(summary[side], metric) for side in sides] for task, summary in summaries.items()}
        lines += _table(heading, what.capitalize() + ".", sides, rows)
    finals = {
        task: [_final_success([r for r in report["runs"] if r["task"] == task and r["side"] == side]) for side in sides]
        for task in summaries
    }
    lines += _table("Final test success", "Median over seeds of the last evaluation's success.", sides, finals)
    lines += [
        "## The best of ours against the best peer",
        "",
        "Per task and metric, the best peer's median over the best variant of ours (each named): above 1, ours "
        "needs less."
        + (
            f" Only variants on the peers' env count here, not {', '.join(f'`{name}`' for name in changes)}."
            if changes
            else ""
        ),
        "",
        "| task | updates | CPU s | wall s |",
        "|---|---|---|---|",
        *(
            f"| {task} | "
            + " | ".join(ratio(summary, same_env, list(peers), m) for m in ("updates", "cpu_s", "wall_s"))
            + " |"
            for task, summary in summaries.items()
        ),
        "",
        "## Runs",
        "",
        "```",
        *(run_line(r) for r in report["runs"]),
        "```",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.peer", description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=TASKS, help="conf/task names")
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="default 0 1 2 (the first only with --smoke)"
    )
    parser.add_argument(
        "--peers",
        nargs="*",
        choices=list(PEERS),
        default=list(PEERS),
        metavar="NAME",
        help=f"of {', '.join(PEERS)} (default: all; none without a name)",
    )
    parser.add_argument("--threshold", type=float, default=0.9, help="test success that counts as solved")
    parser.add_argument("--budget", type=int, default=30_000, help="each peer's env steps per run")
    parser.add_argument(
        "--max-cpu-s",
        type=float,
        default=None,
        help="also stop a peer's run after this many CPU seconds (tqc_push's update costs about 0.5 s here)",
    )
    parser.add_argument("--eval-every", type=int, default=1000, help="the peers' env steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=10, help="the peers' episodes per evaluation")
    parser.add_argument("--epochs", type=int, default=30, help="our epochs per run (the task's protocol)")
    parser.add_argument("--ours", nargs="+", default=None, help="our app's overrides (default: agent=her_td3)")
    parser.add_argument(
        "--variant",
        nargs="+",
        action="append",
        metavar="NAME OVERRIDE",
        help="a variant of ours, by name, and its app overrides (repeat for several; instead of --ours)",
    )
    parser.add_argument(
        "--parallel", type=int, default=2, help="runs at once (default 2: ours beside a peer, the peers in pairs)"
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help=f"tiny budgets, and tqc_push with a batch of {SMOKE_PUSH['batch_size']} and "
        f"{' x '.join(map(str, SMOKE_PUSH['policy_kwargs']['net_arch']))} networks: checks that it runs, "
        "measures nothing",
    )
    parser.add_argument("--out", type=Path, default=None, help="the report (default reports/bench/peer.json)")
    parser.add_argument("--page", type=Path, default=None, help="also write the tables as DIR/README.md")
    args = parser.parse_args()
    if args.variant and args.ours:
        parser.error("give --ours or --variant, not both")
    names = [v[0] for v in args.variant or []]
    bad = [n for n in names if "=" in n or n in PEERS or names.count(n) > 1]
    if bad:
        parser.error(f"each --variant starts with a name of its own, not a peer's, another's or an override: {bad[0]}")
    variants = {v[0]: v[1:] for v in args.variant} if args.variant else {"ours": args.ours or OURS}
    out = args.out or (OUT.parent / "smoke" / OUT.name if args.smoke else OUT)
    seeds = args.seeds or SEEDS
    chosen = list(dict.fromkeys(args.peers))
    if args.smoke:
        seeds = seeds[:1]
    peer_budget = {"budget": args.budget, "eval_every": args.eval_every, "eval_episodes": args.eval_episodes}
    hyperparams: dict[str, dict] = {}
    ours_extra: list[str] = []
    if args.smoke:
        peer_budget = {**SMOKE_PEER, "budget": f"T + {SMOKE_PEER_STEPS}"}
        hyperparams = {name: {"learning_starts": "T + 1", **SMOKE_PEERS.get(name, {})} for name in PEERS}
        ours_extra = SMOKE_OURS
        args.epochs = 1
    if args.max_cpu_s is not None:  # only when given, so that runs made before the option stay in use
        peer_budget["max_cpu_s"] = args.max_cpu_s
    variants = {name: [*overrides, *ours_extra] for name, overrides in variants.items()}
    peers = peers_as_run(hyperparams)

    jobs = []
    for task in args.tasks:
        per_task = smoke_budget(task) if args.smoke else {}
        for seed in seeds:
            run = {"task": task, "seed": seed, "threshold": args.threshold}
            jobs += [(name, {**run, "epochs": args.epochs, "ours": ours}) for name, ours in variants.items()]
            jobs += [(name, {**run, **peer_budget, **hyperparams.get(name, {}), **per_task}) for name in chosen]
    settings = side_settings(args.threshold, peer_budget, peers, args.epochs, variants)
    out.parent.mkdir(parents=True, exist_ok=True)
    finished_log = out.with_suffix(".runs.jsonl")
    kept, others = load_finished(finished_log, settings)
    finished = {(r["side"], r["task"], r["seed"]): r for r in kept}
    todo = [job for job in jobs if (job[0], job[1]["task"], job[1]["seed"]) not in finished]
    if finished or others:
        print(
            f"{len(jobs) - len(todo)} of {len(jobs)} runs already in {finished_log} ({others} other lines there: "
            f"other settings, sides or failed runs); running the other {len(todo)}"
        )
    load_before = os.getloadavg()
    commit = source_commit()
    # Waves of --parallel jobs: with 2, ours and a peer, or two peers, start and end together.
    with ProcessPoolExecutor(args.parallel, mp_context=multiprocessing.get_context("spawn")) as pool:
        for start in range(0, len(todo), args.parallel):
            for record in pool.map(run_job, todo[start : start + args.parallel]):
                record["commit"] = commit
                record["load_average"] = os.getloadavg()[0]  # what else ran beside it, at its end
                record["side_settings"] = settings[record["side"]]
                append_finished(finished_log, record)
                finished[(record["side"], record["task"], record["seed"])] = record
                print(run_line(record), flush=True)
    records = [finished[(side, job["task"], job["seed"])] for side, job in jobs]

    summaries = {
        task: {
            side: summarize([r for r in records if r["task"] == task and r["side"] == side])
            for side in (*variants, *chosen)
        }
        for task in args.tasks
    }
    report = {
        "threshold": args.threshold,
        "tasks": args.tasks,
        "seeds": seeds,
        "smoke": args.smoke,
        "peers": {name: {**peers[name], "library": library(peers[name]["algo"])} for name in chosen},
        "peer_budget": peer_budget,
        "ours": {"epochs": args.epochs, "variants": variants, "env_changes": env_changes(args.tasks, variants)},
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "parallel": args.parallel,
        "ran_now": len(todo),
        "summary": summaries,
        "runs": records,
    }
    out.write_text(json.dumps(report, indent=2) + "\n")
    print("time to solve, median [IQR] over seeds (- : not solved)")
    print(table(summaries))
    print(f"wrote {out}")
    if args.page:
        args.page.mkdir(parents=True, exist_ok=True)
        command = shlex.join(["python", "-m", "benchmarks.peer", *sys.argv[1:]])
        (args.page / "README.md").write_text(page(report, command))
        print(f"wrote {args.page / 'README.md'}")
    failed = [r for r in records if "error" in r]
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed (see 'error' in {out})")


if __name__ == "__main__":
    main()
