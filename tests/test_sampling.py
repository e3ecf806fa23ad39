import math

import numpy as np
import pytest

from tgm.data.sampling import (
    DEMO_AUG,
    KEYFRAME,
    CyclicAlternatingSampler,
    TaskBalancedSampler,
    TaskUniformSampler,
    UniformSampler,
    conventional_breakdown,
    conventional_count,
    conventional_samples,
    optimized_count,
    optimized_samples,
    temporal_histogram,
)

CASES = [
    ([18, 35, 51, 65], 66, 10),
    ([10, 20, 30, 40, 50], 51, 10),     # keyframes on multiples of N
    ([5, 9, 13, 77, 120, 199], 200, 10),
    ([3], 4, 10),
    ([7, 14, 21], 30, 1),
    ([1, 2, 3, 50], 60, 7),
]


@pytest.mark.parametrize("kf,t,n", CASES)
def test_conventional_count_closed_form(kf, t, n):
    s = conventional_samples(kf, t, n)
    assert len(s) == conventional_count(kf, n) == sum(math.ceil(k / n) for k in kf)
    b = conventional_breakdown(kf, n)
    assert b["total"] == len(s)
    assert sum(1 for x in s if x.kind == DEMO_AUG) == b["demo_aug_direct"]
    assert b["per_target"] == temporal_histogram([x.target_keyframe for x in s], len(kf))
    # every keyframe sample observed at the previous keyframe (frame 0 for the first)
    for x in s:
        if x.kind == KEYFRAME:
            assert x.frame == (0 if x.target_keyframe == 0 else kf[x.target_keyframe - 1])
        assert x.frame < kf[x.target_keyframe]
        assert x.target_keyframe == 0 or x.frame >= kf[x.target_keyframe - 1]


def test_conventional_evenly_spaced_is_quadratic():
    k, L, n = 6, 20, 10
    kf = [(j + 1) * L for j in range(k)]
    assert conventional_count(kf, n) == (L // n) * k * (k + 1) // 2


def test_conventional_is_temporally_biased_and_redundant():
    kf = [20, 40, 60, 80, 100]
    s = conventional_samples(kf, 101, 10)
    hist = temporal_histogram([x.target_keyframe for x in s], 5)
    assert hist == [2, 4, 6, 8, 10]
    pairs = [(x.frame, x.target_keyframe) for x in s]
    assert len(set(pairs)) < len(pairs)


@pytest.mark.parametrize("kf,t,n", CASES)
def test_optimized_no_duplicates_and_closed_form(kf, t, n):
    kp, da = optimized_samples(kf, t, n)
    pairs = [(x.frame, x.target_keyframe) for x in kp + da]
    assert len(pairs) == len(set(pairs))
    assert len(kp) == len(kf)
    c = optimized_count(kf, n)
    assert (c["keyframe"], c["demo_aug"]) == (len(kp), len(da))
    # the optimized pairs are exactly the distinct conventional pairs
    conv = {(x.frame, x.target_keyframe) for x in conventional_samples(kf, t, n)}
    assert set(pairs) == conv
    assert all(x.kind == DEMO_AUG and x.frame % n == 0 and x.frame > 0 for x in da)


def test_cyclic_sampler_alternates_and_covers_pools():
    kf, da = np.arange(0, 10), np.arange(100, 130)
    s = CyclicAlternatingSampler.from_pools(kf, da, batch_size=4, keyframe_period=1, demo_aug_period=2, seed=1)
    it = iter(s)
    batches = [next(it) for _ in range(30)]
    for i, b in enumerate(batches):
        pool = kf if i % 3 == 0 else da
        assert np.isin(b, pool).all() and len(b) == 4
        assert s.pool_at(i) == ("keyframe" if i % 3 == 0 else "demo_aug")
    # within an epoch each pool element appears once: the first 10 keyframe draws are a permutation
    kdraws = np.concatenate([b for i, b in enumerate(batches) if i % 3 == 0])
    assert sorted(kdraws[:8].tolist()) == sorted(set(kdraws[:8].tolist()))
    assert set(kdraws[:10].tolist()) == set(kf.tolist())


def test_sampler_determinism_and_exact_resume():
    kf, da = np.arange(7), np.arange(7, 40)
    mk = lambda: CyclicAlternatingSampler.from_pools(kf, da, 5, 2, 1, seed=3)  # noqa: E731
    full = [b.tolist() for _, b in zip(range(40), iter(mk()))]
    again = [b.tolist() for _, b in zip(range(40), iter(mk()))]
    assert full == again
    s = mk()
    it = iter(s)
    first = [next(it).tolist() for _ in range(13)]
    state = s.state_dict()
    import json
    state = json.loads(json.dumps(state))   # survives a checkpoint round trip
    resumed = mk()
    resumed.load_state_dict(state)
    rest = [b.tolist() for _, b in zip(range(27), iter(resumed))]
    assert first + rest == full
    other = CyclicAlternatingSampler.from_pools(kf, da, 5, 2, 1, seed=4)
    assert [b.tolist() for _, b in zip(range(40), iter(other))] != full
    with pytest.raises(ValueError):
        CyclicAlternatingSampler.from_pools(np.arange(8), da, 5, 2, 1, seed=3).load_state_dict(state)


def test_uniform_sampler_interface_and_resume():
    s = UniformSampler(23, 4, seed=0, num_batches=12)
    assert len(s) == 12
    full = [b.tolist() for b in s]
    assert len(full) == 12
    assert sorted(sum(full[:6], [])[:23]) == list(range(23))
    s2 = UniformSampler(23, 4, seed=0, num_batches=12)
    it = iter(s2)
    head = [next(it).tolist() for _ in range(5)]
    st = s2.state_dict()
    s3 = UniformSampler(23, 4, seed=0, num_batches=12)
    s3.load_state_dict(st)
    assert head + [b.tolist() for b in s3] == full
    with pytest.raises(ValueError):
        CyclicAlternatingSampler.from_pools(np.arange(3), np.arange(3), 2).load_state_dict(st)


def test_empty_demo_aug_pool_falls_back_to_keyframes():
    s = CyclicAlternatingSampler.from_pools(np.arange(5), np.array([], int), 2, seed=0)
    it = iter(s)
    assert all(np.isin(next(it), np.arange(5)).all() for _ in range(5))
    with pytest.raises(ValueError):
        CyclicAlternatingSampler.from_pools(np.array([], int), np.array([], int), 2)


def test_task_balanced_sampler_gives_every_task_its_share_and_resumes():
    # task 0: 30 keyframes + 60 demo-aug, task 1: 6 keyframes + 6 demo-aug, task 2: 9 keyframes and no demo-aug
    tasks = np.array([0] * 30 + [1] * 6 + [2] * 9 + [0] * 60 + [1] * 6)
    kf, da = np.arange(45), np.arange(45, 111)
    mk = lambda seed=0: TaskBalancedSampler({KEYFRAME: kf, DEMO_AUG: da}, tasks, 4, seed=seed)  # noqa: E731
    s = mk()
    batches = [s.next_batch() for _ in range(300)]
    draws = np.concatenate(batches)
    assert np.bincount(tasks[draws]).tolist() == [400, 400, 400]            # equal shares, 1200 draws
    for i, b in enumerate(batches):                                       # the pool alternates by batch ...
        pool = kf if i % 2 == 0 else da
        assert np.isin(b[tasks[b] != 2], pool).all()
    assert np.isin(draws[tasks[draws] == 2], kf).all()                    # ... a task without demo-aug keeps its share
    # each (pool, task) is drawn in epochs without replacement: task 1's first 6 keyframe draws are its 6 keyframes
    t1_kf = [i for b in batches[::2] for i in b if tasks[i] == 1][:6]
    assert sorted(t1_kf) == list(range(30, 36))
    # exact resume from a JSON round trip of the state
    import json
    r = mk()
    first = [r.next_batch().tolist() for _ in range(17)]
    state = json.loads(json.dumps(r.state_dict()))
    resumed = mk()
    resumed.load_state_dict(state)
    assert first + [resumed.next_batch().tolist() for _ in range(20)] == [b.tolist() for b in batches[:37]]
    assert [b.tolist() for b in (mk(seed=1).next_batch() for _ in range(10))] != [b.tolist() for b in batches[:10]]
    with pytest.raises(ValueError):
        CyclicAlternatingSampler.from_pools(kf, da, 4).load_state_dict(state)


def test_pool_balance_splits_each_pool_among_its_tasks():
    tasks = np.array([0] * 30 + [1] * 6 + [2] * 9 + [0] * 60 + [1] * 6)
    kf, da = np.arange(45), np.arange(45, 111)
    s = TaskBalancedSampler({KEYFRAME: kf, DEMO_AUG: da}, tasks, 4, {KEYFRAME: 2, DEMO_AUG: 1}, seed=0,
                            balance="pool")
    batches = [s.next_batch() for _ in range(300)]                      # 200 keyframe, 100 demo-aug batches
    kdraws = np.concatenate([b for i, b in enumerate(batches) if i % 3 < 2])
    ddraws = np.concatenate([b for i, b in enumerate(batches) if i % 3 == 2])
    assert np.isin(kdraws, kf).all() and np.isin(ddraws, da).all()       # the alternation is kept exactly
    assert np.bincount(tasks[kdraws]).tolist() == [267, 267, 266]
    assert np.bincount(tasks[ddraws], minlength=3).tolist() == [200, 200, 0]   # task 2 has no demo-aug frames
    with pytest.raises(ValueError, match="balance"):
        TaskBalancedSampler({KEYFRAME: kf}, tasks, 4, balance="sizes")


def test_task_uniform_sampler_balances_the_conventional_replay_and_resumes():
    # RVT-2's task-uniform draws: task 0 holds 40 samples, task 1 holds 8, task 2 holds 4 (in mixed order)
    rng = np.random.default_rng(0)
    tasks = rng.permutation(np.array([0] * 40 + [1] * 8 + [2] * 4))
    mk = lambda seed=0: TaskUniformSampler(len(tasks), tasks, 5, seed=seed)  # noqa: E731
    s = mk()
    batches = [s.next_batch() for _ in range(60)]
    draws = np.concatenate(batches)
    assert np.bincount(tasks[draws]).tolist() == [100, 100, 100]          # equal shares whatever the task sizes
    # within a task: epochs without replacement, so task 2's first 4 draws are its 4 samples
    assert sorted(i for i in draws[tasks[draws] == 2][:4]) == sorted(np.flatnonzero(tasks == 2).tolist())
    import json
    r = mk()
    first = [r.next_batch().tolist() for _ in range(13)]
    state = json.loads(json.dumps(r.state_dict()))
    assert state["kind"] == "task_uniform"
    resumed = mk()
    resumed.load_state_dict(state)
    assert first + [resumed.next_batch().tolist() for _ in range(20)] == [b.tolist() for b in batches[:33]]
    with pytest.raises(ValueError):
        UniformSampler(len(tasks), 5).load_state_dict(state)              # a uniform run never resumes from it


def test_uniform_sampler_without_balance_is_unchanged():
    # task_balance "none" keeps the uniform draws bit for bit (the stream of epoch permutations seeded by
    # (seed, pool 0, epoch)); this pins the first batches of seed 0
    s = UniformSampler(10, 4, seed=0)
    got = [s.next_batch().tolist() for _ in range(3)]
    perm = [np.arange(10)[np.random.default_rng([0, 0, e]).permutation(10)] for e in range(2)]
    assert sum(got, []) == np.concatenate(perm)[:12].tolist()
