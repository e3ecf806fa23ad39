"""Sizing the next study at this study's compute: for each number of training seeds, the episodes per task and
seed that cost what this study cost (its own training and episode seconds), and the power each claim with a
published Δ would have there (``stats.detection_power`` on the claim's own within-seed and seed-by-variant
variances, at the family's Bonferroni level)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from tgm.evaluate.stats import ALPHA, POWER, detection_power
from tgm_reports.claims import claim_results, claim_specs
from tgm_reports.study import Study
from tgm_reports.tables import MEASURED_LABEL, Block, Column, Stat, Table, fmt_duration

EPISODES_KEY, COLOSSEUM_KEY = "eval.episodes", "eval.colosseum_episodes"


def episodes_key(suite: str) -> str:
    """The config key that sets a suite's episodes per task (and setting) and seed."""
    return COLOSSEUM_KEY if suite == "colosseum" else EPISODES_KEY


@dataclass
class Costs:
    seeds: int                   # training seeds of the study
    train_s: float               # one training seed's trainings, every variant (seconds, mean over seeds)
    eval_s: dict[str, float]     # one training seed's episodes, per episodes key (seconds, mean over seeds)
    episodes: dict[str, int]     # episodes per task (and setting) and seed, per episodes key

    @property
    def total_s(self) -> float:
        return self.seeds * (self.train_s + sum(self.eval_s.values()))


def study_costs(study: Study) -> Costs | None:
    """What one training seed cost in this study; None with fewer than two seeds, or where a training's wall time
    or an episode's seconds were not logged (older stores)."""
    seeds = sorted({s for _, s in study.train_runs})
    walls = [t.wall_time_s for t in study.train_runs.values()]
    if len(seeds) < 2 or any(w is None for w in walls):
        return None
    eval_s: Counter = Counter()
    cells: dict[str, Counter] = {}
    for e in study.evals:
        key = episodes_key(e.suite)
        for o in e.outcomes:
            if o.seconds is None:
                return None
            eval_s[key] += o.seconds
            cells.setdefault(key, Counter())[(e.variant, e.split, o.train_seed, o.task, o.setting, o.repeat)] += 1
    if not cells:
        return None
    return Costs(len(seeds), sum(walls) / len(seeds), {k: v / len(seeds) for k, v in sorted(eval_s.items())},
                 {k: max(c.values()) for k, c in sorted(cells.items())})


def equal_compute_designs(costs: Costs, max_seeds: int = 12,
                          over: float = 0.1) -> list[tuple[int, dict[str, int], float]]:
    """(training seeds, episodes per key, compute / this study's) for 2..``max_seeds`` seeds, each with the
    episodes (scaled alike for every key, rounded, at least one) that spend this study's compute; stops where
    the trainings alone would spend it or one episode per key would overspend it by more than ``over``."""
    out = []
    per_seed_eval = sum(costs.eval_s.values())
    for s in range(2, max_seeds + 1):
        f = (costs.total_s / s - costs.train_s) / per_seed_eval
        if f <= 0:
            break
        eps = {k: max(1, round(n * f)) for k, n in costs.episodes.items()}
        spent = s * (costs.train_s + sum(costs.eval_s[k] * eps[k] / costs.episodes[k] for k in eps))
        if spent / costs.total_s > 1 + over:
            break
        out.append((s, eps, spent / costs.total_s))
    return out


def _short(spec: dict) -> str:
    head = spec["label"].split(" (")[0]
    split = f", {spec['split']} seeds" if head.startswith("Table III") else ""
    return f"{head}{split} (Δ {spec['paper'].delta:+.1f})"


def table_design(study: Study) -> Table:
    """The power of each claim with a published Δ under designs of this study's compute."""
    title = "Sizing the next study at this study's compute"
    caption = ("For each number of training seeds: the episodes per task and seed that cost what this study cost, "
               f"and each claim's power ({POWER:.0%} is the target) to detect the paper's Δ with the seed-level t "
               "test at the claims family's Bonferroni level.")
    cols = [Column("Episodes per task and seed", None), Column("COLOSSEUM episodes per task, setting and seed", None),
            Column("Compute vs this study", None)]
    costs = study_costs(study)
    specs = claim_specs(study)
    results = claim_results(study, specs)
    family = sum(r is not None for _, r in results)
    measured = [(sp, r) for sp, (_, r) in zip(specs, results)
                if r is not None and sp["paper"] is not None and sp["paper"].delta and r["groups"] >= 2]
    if costs is None or not measured:
        seeds = len({s for _, s in study.train_runs})
        why = ("no claim with a published Δ and two or more training seeds" if costs is not None else
               "fewer than two training seeds (no estimate of the seed variance)" if seeds < 2 else
               "no training wall time or episode seconds in the store")
        return Table("design", title, caption, "Design", cols, notes=[f"Not computed: {why}."])
    alpha = ALPHA / max(family, 1)
    cols += [Column(_short(sp), "max") for sp, _ in measured] + [Column("Mean power", "max")]
    rows, best = [], None
    for s, eps, share in equal_compute_designs(costs):
        powers = []
        for sp, r in measured:
            key = episodes_key(sp["suite"])
            pairs = r["pairs_per_seed"] * eps[key] / costs.episodes[key]
            powers.append(100.0 * detection_power(sp["paper"].delta / 100.0, s, pairs, r["within_var"],
                                                  r["between_var"], alpha))
        mean = sum(powers) / len(powers)
        if best is None or mean > best[1]:
            best = (s, mean, eps, sum(p >= 100 * POWER for p in powers))
        label = f"{s} training seeds" + (" (this study)" if s == costs.seeds else "")
        rows.append((label, [eps.get(EPISODES_KEY), eps.get(COLOSSEUM_KEY), Stat(100 * share, f"{share:.0%}"),
                             *(Stat(p, f"{p:.0f}%") for p in powers), Stat(mean, f"{mean:.0f}%")]))
    s, mean, eps, reach = best
    seeds_arg = ",".join(map(str, range(s)))
    sets = " ".join(f"--set {k}={v}" for k, v in sorted(eps.items()))
    notes = [
        (f"Compute: one training seed cost {fmt_duration(costs.train_s)} of training (every variant) and "
         + ", ".join(f"{fmt_duration(v)} of episodes ({k} = {costs.episodes[k]})" for k, v in costs.eval_s.items())
         + f" (wall seconds of the trainings and of each episode, as logged); {costs.seeds} seeds: "
         f"{fmt_duration(costs.total_s)}. Demos and replay are the study's fixed costs and are left out. Every "
         "episodes key is scaled by the same factor, rounded."),
        (f"Power: per claim, from its own within-seed variance of the paired differences and its seed-by-variant "
         f"variance (estimated from {costs.seeds} training seeds, so each with {costs.seeds - 1} df: a rough guide), "
         f"at α = {ALPHA:.2f}/{family} (the claims table's family, Holm's first step); its pairs per seed scale with "
         "the episodes."),
        (f"Best mean power at this compute: {s} training seeds × {eps.get(EPISODES_KEY)} episodes per task "
         f"({mean:.0f}%; {reach} of {len(measured)} claims at {POWER:.0%} or more): `tgm ablate --preset study "
         f"--train-seeds {seeds_arg} {sets}`. The claims table's design column gives, per claim, the seeds that "
         "would reach it at any compute.")]
    return Table("design", title, caption, "Design", cols, [Block(MEASURED_LABEL, rows)], notes=notes)
