"""Replay sampling: the conventional (PerAct / RVT-2) strategy versus the optimized one (TGM-VLA Sec. III-A).

Notation: an episode has frames ``0..T-1`` and keyframes reached at frames ``k_0 < k_1 < ... < k_{K-1}``
(``k_0 >= 1``, ``k_{K-1} <= T-1``); ``N = demo_aug_every``. A *sample* is ``(frame, target_keyframe, kind)``: the
observation at ``frame`` labelled with the action of keyframe ``target_keyframe`` (an index into the keyframes;
the replay stores it per sample, its reader returns it under the same name, and training feeds it to the policy
as the proprioceptive ``step``: the number of keyframe actions taken before the one predicted).

**Conventional** (PerAct's ``_add_keypoints_to_replay`` loop, kept by RVT-2 / SAM2Act): for every frame
``i in {0, N, 2N, ...}`` with ``i <= T-2``, drop the keyframes already reached (``k_j <= i``); add
``(i -> first remaining keyframe)`` and then, *again*, every later keyframe transition
``(k_{j-1} -> k_j)`` to the end of the episode. The chain started at ``i = 0`` gives the K keyframe samples
(the first one observed at frame 0); the direct sample of every ``i > 0`` is a demo-augmentation sample and
its chain repeats keyframe samples already present (the redundancy of Fig. 1).

Closed form: keyframe ``j`` is a target once for every sampled frame before it, i.e.
``#{i in {0, N, 2N, ...} : i < k_j} = ceil(k_j / N)`` times, so

    S_conv = sum_j ceil(k_j / N)  =  K  +  (ceil(k_{K-1} / N) - 1)  +  R

i.e. K keyframe samples (the chain from frame 0), ``ceil(k_{K-1}/N) - 1`` direct demo-aug samples (frames
N, 2N, ... before the last keyframe) and ``R`` repeated keyframe transitions (the rest). For evenly spaced
keyframes ``k_j = (j+1) L`` with ``L`` a multiple of N this is ``(L/N) K (K+1) / 2``: quadratic in K.
Keyframe ``j``'s share grows linearly with ``k_j`` (the temporal imbalance: later keyframes are
over-represented). With each sample storing its own observation, storage is proportional to ``S_conv``.

**Optimized**: no duplicated (frame, target) pairs. Keyframe pool: ``(0 -> 0), (k_0 -> 1), ...,
(k_{K-2} -> K-1)`` (K samples). Demo-aug pool: every ``i = mN, m >= 1, i < k_{K-1}``, to the first keyframe
after it, unless that pair is already a keyframe sample (``i`` is itself a keyframe frame):

    S_opt = K + floor((k_{K-1} - 1) / N) - #{j < K-1 : k_j mod N == 0}

before cleaning (the motion-saliency filter then drops demo-aug samples too close to their target).
Observations are stored once per (episode, frame): at most ``K + floor((k_{K-1}-1)/N)`` per episode.

Storage ratio. With keyframes evenly spaced ``L`` frames apart (L a multiple of N) and no cleaning,
``S_opt / S_conv = (K + K L/N - #coinciding) / ((L/N) K (K+1)/2) ~= 2 (1 + N/L) / (K + 1)``: it falls with the
number of keyframes and can never go below ``2 / (K + 1)``, however dense the demo augmentation. The paper's
15% (62/411 GB on RLBench's long demos) needs about K >= 13 keyframes per episode; short tasks (K = 3..7, as
in our quick preset) give 30-60%.

Training consumes the pools through ``CyclicAlternatingSampler`` (batches alternate between the keyframe and
demo-aug pools, ``keyframe_period`` then ``demo_aug_period`` batches per cycle); the conventional baseline uses
``UniformSampler``. ``train.task_balance`` is honoured by both alike: ``TaskBalancedSampler`` for the pools,
``TaskUniformSampler`` (RVT-2's task-uniform draws) for the conventional replay. All are reproducible by seed and
resumable exactly through ``state_dict``.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

KEYFRAME = "keyframe"
DEMO_AUG = "demo_aug"
KINDS = (KEYFRAME, DEMO_AUG)


class SampleRef(NamedTuple):
    frame: int             # observation frame
    target_keyframe: int   # index of the target keyframe
    kind: str              # KEYFRAME or DEMO_AUG


def _check_keyframes(keyframes: Sequence[int], num_frames: int | None = None) -> list[int]:
    ks = [int(k) for k in keyframes]
    if any(b <= a for a, b in zip(ks, ks[1:])):
        raise ValueError(f"keyframe frames must be strictly increasing, got {ks}")
    if ks and ks[0] < 0:
        raise ValueError(f"keyframe frames must be >= 0, got {ks}")
    if num_frames is not None and ks and ks[-1] > num_frames - 1:
        raise ValueError(f"keyframe frame {ks[-1]} beyond the last frame {num_frames - 1}")
    return ks


def next_keyframe(keyframes: Sequence[int], frame: int) -> int | None:
    """Index of the first keyframe reached strictly after ``frame`` (None when none is left)."""
    for j, k in enumerate(keyframes):
        if k > frame:
            return j
    return None


def conventional_samples(keyframes: Sequence[int], num_frames: int, demo_aug_every: int = 10) -> list[SampleRef]:
    """The conventional (PerAct) sample list, duplicates included, in insertion order."""
    ks = _check_keyframes(keyframes, num_frames)
    n = int(demo_aug_every)
    if n < 1:
        raise ValueError("demo_aug_every must be >= 1")
    out: list[SampleRef] = []
    for i in range(0, max(num_frames - 1, 0), n):
        j0 = next_keyframe(ks, i)
        if j0 is None:
            break
        out.append(SampleRef(i, j0, KEYFRAME if i == 0 else DEMO_AUG))
        for j in range(j0 + 1, len(ks)):
            out.append(SampleRef(ks[j - 1], j, KEYFRAME))
    return out


def conventional_count(keyframes: Sequence[int], demo_aug_every: int = 10) -> int:
    """Closed form of ``len(conventional_samples(...))``: ``sum_j ceil(k_j / N)`` (keyframes at frame 0 never
    become targets, matching PerAct, and contribute 0)."""
    n = int(demo_aug_every)
    return int(sum(math.ceil(int(k) / n) for k in keyframes))


def conventional_breakdown(keyframes: Sequence[int], demo_aug_every: int = 10) -> dict:
    """Closed-form counts of the conventional buffer: total, direct demo-aug samples, repeated keyframe samples,
    and the per-keyframe target counts (the temporal histogram ``ceil(k_j / N)``)."""
    n = int(demo_aug_every)
    ks = [int(k) for k in keyframes]
    per_target = [math.ceil(k / n) for k in ks]
    total = sum(per_target)
    last = ks[-1] if ks else 0
    direct = max(0, math.ceil(last / n) - 1)      # frames N, 2N, ... < k_{K-1}
    first_chain = sum(1 for k in ks if k > 0)     # the K keyframe samples started at frame 0
    return {"total": total, "keyframe_samples": first_chain, "demo_aug_direct": direct,
            "repeated_keyframe_samples": total - first_chain - direct, "per_target": per_target}


def optimized_samples(keyframes: Sequence[int], num_frames: int, demo_aug_every: int = 10
                      ) -> tuple[list[SampleRef], list[SampleRef]]:
    """(keyframe pool, demo-aug pool) with no duplicated (frame, target) pair."""
    ks = _check_keyframes(keyframes, num_frames)
    n = int(demo_aug_every)
    if n < 1:
        raise ValueError("demo_aug_every must be >= 1")
    kf: list[SampleRef] = []
    seen: set[tuple[int, int]] = set()
    for j, k in enumerate(ks):
        obs = 0 if j == 0 else ks[j - 1]
        if k <= obs and j == 0:
            continue  # a keyframe at frame 0 is never a target (as in the conventional strategy)
        kf.append(SampleRef(obs, j, KEYFRAME))
        seen.add((obs, j))
    da: list[SampleRef] = []
    for i in range(n, max(num_frames - 1, 0), n):
        j = next_keyframe(ks, i)
        if j is None:
            break
        if (i, j) in seen:
            continue
        seen.add((i, j))
        da.append(SampleRef(i, j, DEMO_AUG))
    return kf, da


def optimized_count(keyframes: Sequence[int], demo_aug_every: int = 10) -> dict:
    """Closed form of the optimized pools (before cleaning)."""
    n = int(demo_aug_every)
    ks = [int(k) for k in keyframes]
    if not ks:
        return {"keyframe": 0, "demo_aug": 0, "total": 0}
    kf = sum(1 for j, k in enumerate(ks) if not (j == 0 and k == 0))
    da = (ks[-1] - 1) // n - sum(1 for k in ks[:-1] if k > 0 and k % n == 0)
    return {"keyframe": kf, "demo_aug": da, "total": kf + da}


def temporal_histogram(targets: Sequence[int], num_positions: int | None = None) -> list[int]:
    """Samples per target keyframe position."""
    t = np.asarray(list(targets), dtype=np.int64)
    size = int(num_positions) if num_positions is not None else (int(t.max()) + 1 if t.size else 0)
    return np.bincount(t, minlength=size).astype(int).tolist() if t.size else [0] * size


# ---------------------------------------------------------------------------------------------------- samplers


def _indices_hash(idx: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(idx, dtype=np.int64).tobytes()).hexdigest()[:16]


class _PoolStream:
    """Endless stream over one pool: epoch e is a permutation seeded by (seed, pool id, e)."""

    def __init__(self, indices, seed: int, pool_id: int, shuffle: bool = True):
        self.indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        self.seed, self.pool_id, self.shuffle = int(seed), int(pool_id), shuffle
        self.epoch, self.pos = 0, 0
        self._perm_epoch, self._perm = -1, None

    def _permutation(self) -> np.ndarray:
        if self._perm_epoch != self.epoch:
            if self.shuffle:
                rng = np.random.default_rng([self.seed, self.pool_id, self.epoch])
                self._perm = self.indices[rng.permutation(self.indices.size)]
            else:
                self._perm = self.indices
            self._perm_epoch = self.epoch
        return self._perm

    def take(self, n: int) -> np.ndarray:
        if self.indices.size == 0:
            raise ValueError("cannot draw from an empty pool")
        out = []
        while n > 0:
            perm = self._permutation()
            m = min(n, perm.size - self.pos)
            out.append(perm[self.pos:self.pos + m])
            self.pos += m
            n -= m
            if self.pos >= perm.size:
                self.epoch, self.pos = self.epoch + 1, 0
        return np.concatenate(out)

    def state(self) -> dict:
        return {"epoch": self.epoch, "pos": self.pos, "size": int(self.indices.size),
                "hash": _indices_hash(self.indices)}

    def load(self, st: dict, name: str) -> None:
        if st["size"] != self.indices.size or st["hash"] != _indices_hash(self.indices):
            raise ValueError(f"sampler state does not match pool {name!r} "
                             f"(size {st['size']} vs {self.indices.size}, or different indices)")
        self.epoch, self.pos = int(st["epoch"]), int(st["pos"])


class CyclicAlternatingSampler:
    """Batches of sample indices alternating between pools, cyclically and reproducibly.

    One cycle is ``periods[name]`` consecutive batches from each pool in order (default: ``keyframe_period``
    batches of keyframe samples, then ``demo_aug_period`` batches of demo-aug samples; 1:1 alternation).
    Each pool is drawn without replacement in seeded epochs (the permutation of epoch e depends only on
    (seed, pool, e)), a batch that runs past the end of a pool continues into its next epoch. Pools with no
    samples or period 0 are left out of the cycle. Iteration is endless unless ``num_batches`` is given; the
    state after each yielded batch is available from ``state_dict()`` and ``load_state_dict`` resumes the exact
    stream (also on a new sampler built from the same pools).
    """

    kind = "cyclic_alternating"

    def __init__(self, pools: Mapping[str, Sequence[int]], batch_size: int, periods: Mapping[str, int] | None = None,
                 seed: int = 0, num_batches: int | None = None, shuffle: bool = True):
        if batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        self.pool_names = list(pools)
        self.periods = {name: int((periods or {}).get(name, 1)) for name in self.pool_names}
        if any(p < 0 for p in self.periods.values()):
            raise ValueError(f"periods must be >= 0, got {self.periods}")
        self.streams = {name: _PoolStream(pools[name], seed, pid, shuffle)
                        for pid, name in enumerate(self.pool_names)}
        self.cycle = [name for name in self.pool_names for _ in range(self.periods[name])
                      if self.streams[name].indices.size > 0]
        if not self.cycle:
            raise ValueError(f"no non-empty pool with a positive period (sizes "
                             f"{ {n: int(s.indices.size) for n, s in self.streams.items()} }, periods {self.periods})")
        self.batch_size, self.seed, self.num_batches = int(batch_size), int(seed), num_batches
        self.step = 0

    @classmethod
    def from_pools(cls, keyframe_indices, demo_aug_indices, batch_size: int, keyframe_period: int = 1,
                   demo_aug_period: int = 1, seed: int = 0, num_batches: int | None = None):
        return cls({KEYFRAME: keyframe_indices, DEMO_AUG: demo_aug_indices}, batch_size,
                   {KEYFRAME: keyframe_period, DEMO_AUG: demo_aug_period}, seed, num_batches)

    def pool_at(self, step: int) -> str:
        """Which pool batch number ``step`` comes from."""
        return self.cycle[step % len(self.cycle)]

    def next_batch(self) -> np.ndarray:
        name = self.pool_at(self.step)
        batch = self.streams[name].take(self.batch_size)
        self.step += 1
        return batch

    def __iter__(self):
        while self.num_batches is None or self.step < self.num_batches:
            yield self.next_batch()

    def __len__(self) -> int:
        if self.num_batches is None:
            raise TypeError("endless sampler has no length (pass num_batches)")
        return int(self.num_batches)

    def state_dict(self) -> dict:
        return {"kind": self.kind, "step": self.step, "seed": self.seed, "batch_size": self.batch_size,
                "periods": dict(self.periods), "streams": {n: s.state() for n, s in self.streams.items()}}

    def load_state_dict(self, state: dict) -> None:
        if state.get("kind") != self.kind:
            raise ValueError(f"state of a {state.get('kind')!r} sampler given to a {self.kind!r} sampler")
        for key in ("seed", "batch_size", "periods"):
            if state[key] != getattr(self, key):
                raise ValueError(f"sampler state has {key}={state[key]!r}, this sampler {getattr(self, key)!r}")
        if set(state["streams"]) != set(self.streams):
            raise ValueError(f"sampler state pools {sorted(state['streams'])} != {sorted(self.streams)}")
        for name, st in state["streams"].items():
            self.streams[name].load(st, name)
        self.step = int(state["step"])


class TaskBalancedSampler(CyclicAlternatingSampler):
    """The cyclic alternation with tasks drawn equally often (the task-uniform replay of YARR that PerAct and RVT
    train their multi-task policies with). Batch ``t`` comes from pool ``cycle[t]`` as in
    ``CyclicAlternatingSampler``; its slots go round-robin over tasks. ``balance="pool"``: over the tasks that
    have samples in that pool (each pool split equally among its tasks); ``balance="task"``: over all tasks, a
    task without samples in the pool (open_drawer has no demo-aug frames) giving one from its next pool in the
    cycle, so every task gets the same share of all draws. Each (pool, task) is its own seeded epoch stream; the
    state resumes the exact stream. (Uniform draws over a pool give a task a share proportional to its samples
    there, so tasks with many demo-aug frames dominate.)
    """

    kind = "task_balanced_cyclic"

    def __init__(self, pools: Mapping[str, Sequence[int]], tasks: Sequence[int], batch_size: int,
                 periods: Mapping[str, int] | None = None, seed: int = 0, num_batches: int | None = None,
                 shuffle: bool = True, balance: str = "task"):
        if balance not in ("task", "pool"):
            raise ValueError(f"balance must be 'task' or 'pool', got {balance!r}")
        super().__init__(pools, batch_size, periods, seed, num_batches, shuffle)   # validation, periods, cycle
        self.balance = balance
        tasks = np.asarray(tasks).reshape(-1)
        idx = {name: self.streams[name].indices for name in self.pool_names}
        self.task_ids = sorted({int(t) for name in self.pool_names if self.periods[name] for t in tasks[idx[name]]})
        # one stream per (pool, task), named "pool/task": the parent's state_dict / load_state_dict apply as they are
        self.streams = {f"{name}/{t}": _PoolStream(idx[name][tasks[idx[name]] == t], seed, pid * 65536 + t, shuffle)
                        for pid, name in enumerate(self.pool_names) for t in self.task_ids}
        # the tasks with samples in each pool (balance="pool"), and each cycle position's count of earlier batches
        # of its pool within the cycle: slot numbers run on per pool, so every task gets its share of every pool
        self.pool_tasks = {name: [t for t in self.task_ids if self.streams[f"{name}/{t}"].indices.size]
                           for name in self.pool_names}
        self._before = [self.cycle[:k].count(name) for k, name in enumerate(self.cycle)]

    def _slot_tasks(self, step: int) -> list[int]:
        name, k = self.pool_at(step), step % len(self.cycle)
        tasks = self.task_ids if self.balance == "task" else self.pool_tasks[name]
        first = ((step // len(self.cycle)) * self.cycle.count(name) + self._before[k]) * self.batch_size
        return [tasks[(first + j) % len(tasks)] for j in range(self.batch_size)]

    def _stream(self, step: int, task: int) -> _PoolStream:
        k = step % len(self.cycle)
        for i in range(len(self.cycle)):
            stream = self.streams[f"{self.cycle[(k + i) % len(self.cycle)]}/{task}"]
            if stream.indices.size:
                return stream
        raise AssertionError(f"task {task} has no samples")   # task_ids holds only tasks with samples

    def next_batch(self) -> np.ndarray:
        batch = np.concatenate([self._stream(self.step, t).take(1) for t in self._slot_tasks(self.step)])
        self.step += 1
        return batch

    def state_dict(self) -> dict:
        return {**super().state_dict(), "balance": self.balance}

    def load_state_dict(self, state: dict) -> None:
        if state.get("kind") == self.kind and state.get("balance") != self.balance:
            raise ValueError(f"sampler state has balance={state.get('balance')!r}, this sampler {self.balance!r}")
        super().load_state_dict(state)


class UniformSampler(CyclicAlternatingSampler):
    """Uniform batches over all samples (seeded epochs without replacement): the conventional baseline."""

    kind = "uniform"

    def __init__(self, num_samples: int | Sequence[int], batch_size: int, seed: int = 0,
                 num_batches: int | None = None, shuffle: bool = True):
        idx = np.arange(num_samples) if isinstance(num_samples, (int, np.integer)) else np.asarray(num_samples)
        super().__init__({"all": idx}, batch_size, {"all": 1}, seed, num_batches, shuffle)


class TaskUniformSampler(TaskBalancedSampler):
    """The conventional baseline's draws with tasks drawn equally often: RVT-2's ``sample_distribution_mode:
    task_uniform`` (YARR's ``TaskUniformReplayBuffer``: a task uniformly, then a transition uniformly within it).

    One pool of all samples, split by task: the slots of every batch go round-robin over the tasks and each task is
    its own seeded epoch stream without replacement (``TaskBalancedSampler`` with a single pool), so every task gets
    the same share of the draws, the same way the optimized variants' ``train.task_balance`` balances their pools;
    YARR draws the same distribution at random (tasks with replacement, transitions with replacement), this is its
    stratified, reproducible and exactly resumable form. With one pool ``balance`` "pool" and "task" coincide.
    """

    kind = "task_uniform"

    def __init__(self, num_samples: int | Sequence[int], tasks: Sequence[int], batch_size: int, seed: int = 0,
                 num_batches: int | None = None, shuffle: bool = True, balance: str = "pool"):
        idx = np.arange(num_samples) if isinstance(num_samples, (int, np.integer)) else np.asarray(num_samples)
        super().__init__({"all": idx}, tasks, batch_size, {"all": 1}, seed, num_batches, shuffle, balance)


__all__ = ["KEYFRAME", "DEMO_AUG", "KINDS", "SampleRef", "next_keyframe", "conventional_samples",
           "conventional_count", "conventional_breakdown", "optimized_samples", "optimized_count",
           "temporal_histogram", "CyclicAlternatingSampler", "TaskBalancedSampler", "TaskUniformSampler",
           "UniformSampler"]
