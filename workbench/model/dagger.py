"""DAgger (and DART) in the simulator: the learned driver meets the states its own errors lead to.

Round 0 is the data set (the expert's own runs). In each round r >= 1 the current model drives
``episodes`` scenarios of a preset (seeds ``ROLLOUT_SEED_BASE + ...``: never a data set's, never
``evaluate closed-loop``'s), mixed with the expert: at every control step the expert's command is
executed with probability ``beta_r = beta0 * decay^(r-1)``, the model's otherwise (seeded). The
expert runs in shadow on the same observations (its state machine advancing as it would), and
every visited control step is labelled with its command. The new steps become windows appended to
the training set (the data set's validation runs stay the validation set), and the model is
retrained from its last weights. Each round's checkpoint, its data counts and its closed-loop
score on ``select`` scenarios (seeds ``SELECT_SEED_BASE + i``, used by nothing else) are kept and
listed in ``metrics.json``; the final model (``OUT/model.pt``) is the round with the best
selection score (``choose``), named in ``metrics.json`` as ``chosen_round``. A round's rollouts (every
step's input features and the expert's label, per episode) are kept in ``round-N/episodes.npz``, so
an interrupted run resumes: called again with the same ``out``, data set and options, it reloads
the finished rounds (their data and the last weights) and goes on with the next; each round seeds
its own training and mixing, so a resumed run gives what an uninterrupted one would.

DART (``mode="dart"``): the expert drives every rollout (beta = 1) with Gaussian noise of
``noise`` rad/s on the commands it executes; labels are its clean commands.

Training in a round uses a larger batch than the paper's 20 (256) at the paper's learning rate
(the square-root scaling rule diverged), and a stride over the aggregated windows so that a
round's retraining costs about the same whatever the data grows to.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sims.campaign import run
from sims.scenario import preset_scenario, preset_size
from workbench.core.config import Config
from workbench.core.controller import Observation, TrackCommand
from workbench.core.executor import Executor, make_executor
from workbench.core.expert import ExpertController
from workbench.core.features import FEATURES, TARGETS, FeatureStream
from workbench.core.files import atomic_file, pack, unpack, write_bytes_atomic, write_text_atomic
from workbench.model import closed_loop, onnx_io, registry
from workbench.model.checkpoint import Checkpoint, ModelError, Policy, load, save
from workbench.model.policy import LearnedController
from workbench.model.train import (
    Split,
    TrainOptions,
    fit_policy,
    load_split,
    make_checkpoint,
    predict,
    scores,
    stats_tensors,
)

ROLLOUT_SEED_BASE = 200_000
SELECT_SEED_BASE = 250_000
# A round's training: batch 256 (the paper's is 20) at the paper's learning rate 0.005 (scaled
# by sqrt(256 / 20) = 3.6, to 0.018, the Attention-LSTM diverged within 10 epochs: measured),
# every 4th window an epoch, early stopping after 6 epochs without progress.
ROUND_TRAINING = TrainOptions(epochs=40, patience=6, lr=0.005, batch=256, stride=4)


@dataclass(frozen=True)
class DaggerOptions:
    preset: str = "paper-500"
    rounds: int = 3
    episodes: int = 100
    beta0: float = 0.5
    decay: float = 0.5
    mode: str = "dagger"  # dagger | dart
    noise: float = 0.5  # DART: rad/s on the executed expert command
    select: int = 40  # closed-loop scenarios scored after every round
    backend: str = "physics"
    workers: int = 2
    seed: int = 0
    executor: str = "local"
    address: str | None = None
    train: TrainOptions = field(default_factory=lambda: ROUND_TRAINING)
    first_epochs: int = 60  # round 0 trains from scratch: at most this many epochs (patience >= 10)
    init: str | None = None  # round 0 is this checkpoint (same model, features, window, data set)


class Mixed:
    """The learner and the expert on the same observations; one of them drives, both are asked."""

    def __init__(
        self,
        learner: LearnedController | None,
        expert: ExpertController,
        beta: float,
        noise: float,
        seed: int,
        features: list[str],
        trigger_distance_m: float,
    ) -> None:
        self.learner, self.expert, self.beta, self.noise = learner, expert, beta, noise
        caps = tuple(g.max_range_m for g in expert.cfg.sensors.sonar.groups())
        self.stream = FeatureStream(features, caps, trigger_distance_m)  # the data set's inputs, as it defines them
        self.rng = np.random.default_rng([seed, 16])
        self.rows: list[np.ndarray] = []
        self.labels: list[tuple[float, float]] = []
        self.learned_steps = 0

    def reset(self, initial_heading: float) -> None:
        self.stream.reset(initial_heading)
        self.expert.reset(initial_heading)
        if self.learner is not None:
            self.learner.reset(initial_heading)
        self.rows, self.labels, self.learned_steps = [], [], 0

    def step(self, obs: Observation) -> TrackCommand:
        label = self.expert.step(obs)
        self.rows.append(self.stream.row(obs))
        self.labels.append((label.omega_l, label.omega_r))
        if self.learner is not None:
            mine = self.learner.step(obs)  # always: the learner keeps its own window
            if self.rng.random() >= self.beta:
                self.learned_steps += 1
                return mine
        if self.noise > 0.0:
            nl, nr = self.rng.normal(0.0, self.noise, 2)
            return TrackCommand(label.omega_l + float(nl), label.omega_r + float(nr), label.decision)
        return label


def _rollout(task: dict[str, Any], ckpt_tar: bytes | None = None) -> dict[str, Any]:
    cfg: Config = task["config"]
    sc = preset_scenario(task["preset"], task["index"], cfg, seed=task["seed"])
    ckpt = unpack(ckpt_tar) / "model.pt" if ckpt_tar is not None else task["ckpt"]
    learner = LearnedController(ckpt, cfg) if task["beta"] < 1.0 else None
    mix = Mixed(
        learner,
        ExpertController(cfg),
        task["beta"],
        task["noise"],
        task["seed"],
        task["features"],
        task["trigger_distance_m"],
    )
    rec = run(sc, cfg, task["backend"], controller=mix)
    return {
        "run_id": f"dagger-r{task['round']}-{rec.run_id}",
        "seed": task["seed"],
        "slope_kind": sc.slope_kind,
        "slope_deg": sc.slope_deg,
        "outcome": rec.outcome,
        "features": np.asarray(mix.rows, dtype=np.float32),
        "labels": np.asarray(mix.labels, dtype=np.float32),
        "learned_steps": mix.learned_steps,
    }


def windows_of(rows: np.ndarray, labels: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """The data set's windows of one run's steps: each window ends at a step >= window - 1."""
    n = rows.shape[0]
    if n < window:
        return np.zeros((0, window, rows.shape[1]), np.float32), np.zeros((0, labels.shape[1]), np.float32)
    idx = np.arange(window - 1, n)[:, None] + np.arange(1 - window, 1)[None, :]
    return rows[idx], labels[window - 1 :]


@dataclass(frozen=True)
class Round:
    """One round of DAgger: its rollouts (none in round 0), the fit on everything gathered so
    far, its validation and selection scores and its checkpoint."""

    round: int
    beta: float
    checkpoint: str
    episodes: int = 0
    episode_outcomes: dict[str, int] = field(default_factory=dict)
    learned_steps: int = 0
    new_windows: int = 0
    train_windows: int = 0
    epochs_run: int = 0
    best_epoch: int = 0
    val: dict[str, float] = field(default_factory=dict)
    on_policy_before: dict[str, float] = field(default_factory=dict)  # the last model on the new rollouts
    rollout_seconds: float = 0.0
    train_seconds: float = 0.0
    select_seconds: float = 0.0
    select: dict[str, Any] = field(default_factory=dict)  # runs, successes, wilson95, outcomes ({}: none)
    history: list[dict[str, float]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        return {k: out[k] for k in ROUND_KEYS}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Round:
        """A round of an earlier run's metrics.json (keys it lacks take their defaults)."""
        return cls(**{k: d[k] for k in ROUND_KEYS if k in d})


# metrics.json's order of a round's keys
ROUND_KEYS = (
    "round",
    "beta",
    "episodes",
    "episode_outcomes",
    "learned_steps",
    "new_windows",
    "train_windows",
    "epochs_run",
    "best_epoch",
    "val",
    "on_policy_before",
    "rollout_seconds",
    "train_seconds",
    "select_seconds",
    "select",
    "checkpoint",
    "history",
)


@dataclass(frozen=True)
class DaggerRun:
    """A DAgger (or DART) run: its options, every round, and the round handed out as
    ``checkpoint`` (``chosen_round``; None while rounds are still to come). ``to_json()`` is
    ``OUT/metrics.json``."""

    model: str
    mode: str
    dataset: str
    preset: str
    options: dict[str, Any]
    rounds: tuple[Round, ...]
    checkpoint: str
    chosen_round: int | None
    rollout_seed_base: int = 0
    select_seed_base: int = 0

    def to_json(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "mode": self.mode,
            "dataset": self.dataset,
            "preset": self.preset,
            "options": self.options,
            "rollout_seed_base": self.rollout_seed_base,
            "select_seed_base": self.select_seed_base,
            "rounds": [r.to_json() for r in self.rounds],
            "checkpoint": self.checkpoint,
            "chosen_round": self.chosen_round,
        }


def dagger(
    dataset: str | Path,
    model: str,
    out: str | Path,
    opts: DaggerOptions | None = None,
    config: Config | None = None,
    slope_class: str = "pooled",
    progress: bool = True,
) -> DaggerRun:
    """Run DAgger (or DART) from a data set; write every round under ``out`` and return the run."""
    o = opts or DaggerOptions()
    cfg = config or Config()
    spec = registry.spec(model)
    if spec.fit != "gradient":
        raise ModelError(f"{model} is not trained by gradient descent; DAgger retrains networks only")
    if o.mode not in ("dagger", "dart"):
        raise ModelError(f" must be dagger or dart, got {o.mode!r}", param="mode")
    if o.rounds < 1 or o.episodes < 1 or not 0.0 <= o.beta0 <= 1.0 or not 0.0 < o.decay <= 1.0:
        raise ModelError(" and --episodes must be >= 1, --beta in [0, 1] and --beta-decay in (0, 1]", param="rounds")
    folder, dest = Path(dataset), Path(out)
    dest.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, o.train.threads))
    torch.manual_seed(o.seed)
    run_ = _Run.start(model, o, cfg, folder, dest, slope_class)
    rounds = _finished(dest, model, o, folder)
    _resume(dest, rounds, run_.window, run_.xs, run_.ys, run_.train_runs)
    last_ckpt = dest / "round-0" / "model.pt"
    if rounds:
        last_ckpt = Path(rounds[-1].checkpoint)
        run_.net.load_state_dict(load(last_ckpt).state)
        if progress:
            print(f"resuming {dest}: rounds 0..{rounds[-1].round} done, going on with round {len(rounds)}")
    with make_executor(o.executor, o.workers, o.address) as executor:  # one pool for every round
        for r in range(len(rounds), o.rounds + 1):
            entry = run_.round(r, last_ckpt, executor, progress)
            last_ckpt = Path(entry.checkpoint)
            rounds.append(entry)
            _write(dest, model, o, folder, rounds)
    chosen = choose(rounds)
    best = Path(rounds[chosen].checkpoint)
    write_bytes_atomic(dest / "model.pt", best.read_bytes())
    if best.with_name("model.onnx").is_file():
        write_bytes_atomic(dest / "model.onnx", best.with_name("model.onnx").read_bytes())
    return _write(dest, model, o, folder, rounds, chosen)


@dataclass
class _Run:
    """One DAgger run's fixed parts (the network, its data set, the scenes it may draw) and the
    training set it grows, round by round."""

    model: str
    o: DaggerOptions
    cfg: Config
    folder: Path
    dest: Path
    slope_class: str
    manifest: dict[str, Any]
    feats: list[str]
    window: int
    st: dict[str, torch.Tensor]
    mcfg: Any
    net: torch.nn.Module
    policy: Policy
    va: Split
    kinds: set[str]
    size: int
    xs: list[np.ndarray]
    ys: list[np.ndarray]
    train_runs: list[str]

    @classmethod
    def start(cls, model: str, o: DaggerOptions, cfg: Config, folder: Path, dest: Path, slope_class: str) -> _Run:
        tr, info = load_split(folder, slope_class, "train")
        va, _ = load_split(folder, slope_class, "val")
        manifest = info["info"]
        feats, window = list(manifest["features"]), int(manifest["window"])
        st = stats_tensors(info["stats"], feats, list(TARGETS))
        mcfg = registry.make_config(model, o.train.arch)  # the network's settings (say those 'tune' chose)
        net = registry.build(model, len(feats), len(TARGETS), window, mcfg)
        kinds = set(closed_loop.SLOPE_CLASSES.get(slope_class, closed_loop.SLOPE_CLASSES["pooled"]))
        return cls(
            model=model,
            o=o,
            cfg=cfg,
            folder=folder,
            dest=dest,
            slope_class=slope_class,
            manifest=manifest,
            feats=feats,
            window=window,
            st=st,
            mcfg=mcfg,
            net=net,
            policy=Policy(net, st),
            va=va,
            kinds=kinds,
            size=preset_size(o.preset),
            xs=[tr.x],
            ys=[tr.y],
            train_runs=list(manifest["sets"][slope_class]["runs"]["train"]),
        )

    @property
    def y_std(self) -> np.ndarray:
        return self.st["y_std"].numpy().astype(np.float64)

    def gather(
        self, r: int, beta: float, last_ckpt: Path, executor: Executor, progress: bool
    ) -> tuple[list[dict[str, Any]], dict[str, float]]:
        """Round ``r``'s rollouts by the last model, kept in ``round-r/`` and appended to the
        training set; the last model's error on the states its own driving led to, before it
        learns them."""
        o = self.o
        trigger = float(self.manifest.get("trigger_distance_m", self.cfg.expert.trigger_distance_m))
        plan = _plan(o, r, self.size, self.kinds, self.cfg)
        new = _rollouts(o, r, beta, last_ckpt, plan, self.cfg, self.feats, trigger, executor, progress)
        rdir = self.dest / f"round-{r}"
        rdir.mkdir(parents=True, exist_ok=True)
        _save_episodes(rdir / "episodes.npz", new)
        fresh = [windows_of(e["features"], e["labels"], self.window) for e in new]
        for e, (wx, wy) in zip(new, fresh, strict=True):
            self.xs.append(wx)
            self.ys.append(wy)
            self.train_runs.append(e["run_id"])
        self.policy.eval()
        on_policy: dict[str, float] = {}
        if sum(len(f[1]) for f in fresh):
            on_policy = scores(
                predict(self.policy, np.concatenate([f[0] for f in fresh])),
                np.concatenate([f[1] for f in fresh]),
                self.y_std,
            )
        return new, on_policy

    def round(self, r: int, last_ckpt: Path, executor: Executor, progress: bool) -> Round:
        """Round ``r``: its rollouts (r >= 1), training on everything so far, its checkpoint and
        its selection score; the round's entry of metrics.json."""
        o, model = self.o, self.model
        torch.manual_seed(o.seed * 1000 + r)
        rng = np.random.default_rng([o.seed, r])
        t0 = time.perf_counter()
        new: list[dict[str, Any]] = []
        on_policy: dict[str, float] = {}
        beta = 1.0
        if r > 0:
            beta = 1.0 if o.mode == "dart" else o.beta0 * o.decay ** (r - 1)
            new, on_policy = self.gather(r, beta, last_ckpt, executor, progress)
        rollout_s = time.perf_counter() - t0
        x_all, y_all = np.concatenate(self.xs), np.concatenate(self.ys)
        agg = Split(x_all, y_all, np.zeros(len(x_all), dtype=object), np.zeros(len(x_all)))
        t1 = time.perf_counter()
        if r == 0 and o.init:  # round 0 is a given checkpoint
            self.net.load_state_dict(_initial(Path(o.init), model, self.feats, self.window, self.folder).state)
            best_epoch, epochs, history = 0, 0, list[dict[str, float]]()
        else:
            topt = o.train if r else replace(o.train, epochs=o.first_epochs, patience=max(o.train.patience, 10))
            best_epoch, epochs, history = fit_policy(
                self.policy, agg, self.va, topt, rng, progress, f"{model} round {r}"
            )
        train_s = time.perf_counter() - t1
        self.policy.eval()
        val = scores(predict(self.policy, self.va.x), self.va.y, self.y_std)
        ck = make_checkpoint(
            model,
            self.mcfg,
            {k: v.detach().clone() for k, v in self.net.state_dict().items()},
            self.manifest,
            self.folder,
            self.slope_class,
            o.seed,
            self.st,
            list(self.train_runs),
            dagger={"mode": o.mode, "round": r, "beta": beta},
        )
        ckpt = _save_round(self.dest / f"round-{r}", ck)
        t2 = time.perf_counter()
        sel = _select(ckpt, o, self.cfg, self.kinds, self.size, executor)
        return Round(
            round=r,
            beta=beta,
            episodes=len(new),
            episode_outcomes=_count(e["outcome"] for e in new),
            learned_steps=int(sum(e["learned_steps"] for e in new)),
            new_windows=int(sum(max(0, len(e["features"]) - self.window + 1) for e in new)),
            train_windows=len(x_all),
            epochs_run=epochs,
            best_epoch=best_epoch,
            val=val,
            on_policy_before=on_policy,
            rollout_seconds=round(rollout_s, 2),
            train_seconds=round(train_s, 2),
            select_seconds=round(time.perf_counter() - t2, 2),
            select=sel,
            checkpoint=str(ckpt),
            history=history,
        )


def _save_round(rdir: Path, ck: Checkpoint) -> Path:
    """A round's checkpoint and its ONNX export, under ``rdir``; the checkpoint's path."""
    rdir.mkdir(parents=True, exist_ok=True)
    save(ck, rdir / "model.pt")
    onnx_io.export(ck, rdir / "model.onnx")
    return rdir / "model.pt"


def _resume(
    dest: Path,
    rounds: list[Round],
    window: int,
    xs: list[np.ndarray],
    ys: list[np.ndarray],
    train_runs: list[str],
) -> None:
    """The windows of the finished rounds' rollouts, added to the aggregate (a resumed run)."""
    for entry in rounds:
        if entry.round > 0:
            for feat, lab, run_id in _episodes(dest / f"round-{entry.round}" / "episodes.npz"):
                wx, wy = windows_of(feat, lab, window)
                xs.append(wx)
                ys.append(wy)
                train_runs.append(run_id)


def _rollouts(
    o: DaggerOptions,
    r: int,
    beta: float,
    ckpt: Path,
    tasks: list[dict[str, Any]],
    cfg: Config,
    feats: list[str],
    trigger_distance_m: float,
    executor: Any,
    progress: bool,
) -> list[dict[str, Any]]:
    """Round ``r``'s rollouts: the model of ``ckpt`` drives (mixed with the expert by ``beta``,
    or the noisy expert for DART) on ``tasks``, every step labelled by the expert; by seed."""
    jobs = [
        {
            **t,
            "ckpt": str(ckpt),
            "beta": beta,
            "noise": o.noise if o.mode == "dart" else 0.0,
            "round": r,
            "preset": o.preset,
            "backend": o.backend,
            "config": cfg,
            "features": feats,
            "trigger_distance_m": trigger_distance_m,
        }
        for t in tasks
    ]
    shared = pack(ckpt.parent, ("model.pt", "model.onnx")) if o.executor == "ray" else None
    it = executor.map_unordered(_rollout, jobs, shared)
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        it = tqdm(it, total=len(jobs), desc=f"round {r} rollouts", unit="run", leave=False)
    return sorted(it, key=lambda e: e["seed"])


def choose(rounds: list[Round]) -> int:
    """The round whose model becomes OUT/model.pt: the best score on the selection scenarios
    (seeds nothing else uses, so evaluation stays unseen), the later round on a tie; the last
    round when there was no selection."""
    if not any(r.select for r in rounds):
        return len(rounds) - 1
    return max(range(len(rounds)), key=lambda i: (rounds[i].select.get("successes", -1), i))


def _save_episodes(path: Path, episodes: list[dict[str, Any]]) -> None:
    """A round's rollouts, step by step (atomically): features, expert labels, per-episode lengths and ids."""
    width = episodes[0]["features"].shape[-1] if episodes else len(FEATURES)
    feats = [np.zeros((0, width), np.float32)] + [e["features"].reshape(-1, width) for e in episodes]
    labels = [np.zeros((0, len(TARGETS)), np.float32)] + [e["labels"].reshape(-1, len(TARGETS)) for e in episodes]
    with atomic_file(path) as tmp, tmp.open("wb") as f:
        np.savez_compressed(
            f,
            features=np.concatenate(feats),
            labels=np.concatenate(labels),
            lengths=np.asarray([len(e["features"]) for e in episodes], dtype=np.int64),
            run_ids=np.asarray([e["run_id"] for e in episodes], dtype=np.str_),
            seeds=np.asarray([e["seed"] for e in episodes], dtype=np.int64),
            outcomes=np.asarray([e["outcome"] for e in episodes], dtype=np.str_),
        )


def _episodes(path: Path) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """The episodes ``_save_episodes`` wrote, in order (plain arrays: no pickle)."""
    if not path.is_file():
        raise ModelError(f"{path}: a finished round's rollouts are missing; run DAgger again with a fresh --out")
    with np.load(path, allow_pickle=False) as z:
        feats, labels, lengths, ids = z["features"], z["labels"], z["lengths"], z["run_ids"]
    ends = np.cumsum(lengths)
    if len(ends) and (ends[-1] != len(feats) or len(feats) != len(labels)):
        raise ModelError(f"{path}: episode lengths do not match the steps stored; run DAgger again with a fresh --out")
    starts = ends - lengths
    return [(feats[a:b], labels[a:b], str(i)) for a, b, i in zip(starts, ends, ids, strict=True)]


# The command-line flag of each option, for the messages.
FLAGS = {"beta0": "--beta", "decay": "--beta-decay", "train": "training (--batch, --lr, --epochs, --stride, --threads)"}
# Options that may change between an interrupted run and its resumption (they do not change results).
RESUMABLE = ("rounds", "workers", "executor", "address")


def _initial(path: Path, model: str, feats: list[str], window: int, folder: Path) -> Checkpoint:
    """A checkpoint round 0 may start from: the same network on the same data set's inputs."""
    ck = load(path)
    why = (
        f"is a {ck.model}, not a {model}"
        if ck.model != model
        else f"has a {ck.meta.get('window')}-step window, the data set {window}"
        if int(ck.meta.get("window", -1)) != window
        else "has other input features"
        if list(ck.meta.get("features", [])) != feats
        else f"was trained on {ck.meta.get('dataset')}, not {folder.resolve()}"
        if ck.meta.get("dataset") != str(folder.resolve())
        else ""
    )
    if why:
        raise ModelError(
            f" {path}: the checkpoint {why}; give one trained on this data set, or leave --init out", param="init"
        )
    return ck


def _finished(dest: Path, model: str, o: DaggerOptions, folder: Path) -> list[Round]:
    """The rounds an earlier run with the same model, data set and options finished under ``dest``."""
    path = dest / "metrics.json"
    if not path.is_file():
        return []
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelError(f"{path}: unreadable ({exc}); choose a fresh --out") from exc
    mine, theirs = _options(o), old.get("options", {})
    differ = sorted(
        k
        for k in set(mine) & set(theirs)
        if k not in RESUMABLE and json.dumps(mine[k], sort_keys=True) != json.dumps(theirs[k], sort_keys=True)
    )
    if old.get("model") != model or old.get("dataset") != str(folder) or differ:
        what = ", ".join(FLAGS.get(k, f"--{k.replace('_', '-')}") for k in differ) or "--model or --dataset"
        raise ModelError(
            f"{dest} holds another DAgger run (different {what}); choose a fresh --out or repeat its options"
        )
    done = [Round.from_json(r) for r in old.get("rounds", []) if Path(r.get("checkpoint", "")).is_file()]
    return done[: o.rounds + 1]


def _plan(o: DaggerOptions, r: int, size: int, kinds: set[str], cfg: Config) -> list[dict[str, Any]]:
    tasks: list[dict[str, Any]] = []
    j = 0
    while len(tasks) < o.episodes and j < 50 * o.episodes:
        seed = ROLLOUT_SEED_BASE + 10_000 * r + j
        i = j % size if size > 1 else 0
        j += 1
        sc = preset_scenario(o.preset, i, cfg, seed=seed)
        if sc.slope_kind in kinds:
            tasks.append({"index": i, "seed": seed})
    return tasks


def _select(ckpt: Path, o: DaggerOptions, cfg: Config, kinds: set[str], size: int, pool: Executor) -> dict[str, Any]:
    """The round's closed-loop score on the selection scenarios (the model alone)."""
    if o.select <= 0:
        return {}
    res = closed_loop.evaluate(
        ckpt,
        preset=o.preset,
        runs=o.select,
        seed_base=SELECT_SEED_BASE,
        backend=o.backend,
        workers=o.workers,
        config=cfg,
        progress=False,
        drivers=("model",),
        pool=pool,
    )
    m = res.drivers["model"]
    return {"runs": m.runs, "successes": m.successes, "wilson95": list(m.wilson95), "outcomes": m.outcomes}


def _count(items: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in items:
        out[k] = out.get(k, 0) + 1
    return out


def _write(
    dest: Path, model: str, o: DaggerOptions, folder: Path, rounds: list[Round], chosen: int | None = None
) -> DaggerRun:
    run = DaggerRun(
        model=model,
        mode=o.mode,
        dataset=str(folder),
        preset=o.preset,
        options=_options(o),
        rounds=tuple(rounds),
        checkpoint=str(dest / "model.pt"),
        chosen_round=chosen,
        rollout_seed_base=ROLLOUT_SEED_BASE,
        select_seed_base=SELECT_SEED_BASE,
    )
    write_text_atomic(dest / "metrics.json", json.dumps(run.to_json(), indent=1))
    return run


def _options(o: DaggerOptions) -> dict[str, Any]:
    return {
        **{k: v for k, v in o.__dict__.items() if k != "train"},
        # arch only where given: runs written before it existed resume as they were
        "train": {k: v for k, v in o.train.__dict__.items() if k != "init" and not (k == "arch" and v is None)},
    }


__all__ = ["DaggerOptions", "DaggerRun", "Mixed", "Round", "dagger", "load", "windows_of"]
