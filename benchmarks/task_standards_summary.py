"""The task-suite standards table (Markdown) from benchmarks/task_standards.sh's outputs:
    python benchmarks/task_standards_summary.py docs/results/task_suite"""
import json, sys, glob, os
OUT = sys.argv[1]
NEW = "drag_stick hockey place_wine_at_rack_location put_groceries_in_cupboard place_cups empty_dishwasher light_bulb_in sweep_to_dustpan_of_size".split()
def load(p):
    try: return json.load(open(p))
    except Exception: return None
def oracle(folder):
    if not os.path.exists(f"{folder}/episodes.jsonl"): return {}
    out = {}
    for l in open(f"{folder}/episodes.jsonl"):
        r = json.loads(l); k = (r["task"], r.get("perturbation") or "none")
        ok, n, fails = out.get(k, (0, 0, []))
        out[k] = (ok + bool(r["success"]), n + 1, fails + ([r["seed"]] if not r["success"] else []))
    return out
orc = {**oracle(f"{OUT}/oracle_rlbench"), **oracle(f"{OUT}/oracle_colosseum")}
# place_cups was fixed after the first oracle run (its rerun on the fixed code replaces its rows)
pc = {**oracle(f"{OUT}/pc_oracle_rlbench"), **oracle(f"{OUT}/pc_oracle_colosseum")}
if pc:
    orc = {k: v for k, v in orc.items() if k[0] != "place_cups"} | pc
rnd = oracle(f"{OUT}/random10")
f1 = (load(f"{OUT}/f1.json") or {}).get("tasks", {})
print("| task | expert, training seeds 0-49 (worst setting) | settings at 100% / swept | oracle, 25 test seeds (worst setting) | random | keyframe F1 |")
print("|---|---|---|---|---|---|")
for t in NEW:
    ex = {**(load(f"{OUT}/expert_{t}.json") or {}), **(load(f"{OUT}/expertv_{t}.json") or {})}
    if ex:
        worst = min(ex.items(), key=lambda kv: kv[1]["success_rate"])
        e = f"{100*worst[1]['success_rate']:.0f}% ({worst[0].split('/')[1]}; failed seeds {worst[1]['failed_seeds'][:5]})" if worst[1]["success_rate"] < 1 else "100% in every setting"
        full = f"{sum(v['success_rate'] == 1 for v in ex.values())} / {len(ex)}"
    else: e, full = "not run", "-"
    o = {k[1]: v for k, v in orc.items() if k[0] == t}
    if o:
        w = min(o.items(), key=lambda kv: kv[1][0] / kv[1][1])
        os_ = f"{w[1][0]}/{w[1][1]} ({w[0]}; seeds {w[1][2][:3]})" if w[1][0] < w[1][1] else (f"{w[1][0]}/{w[1][1]} in all {len(o)} settings" if len({v[1] for v in o.values()}) == 1 else f"100% in all {len(o)} settings ({min(v[1] for v in o.values())}-{max(v[1] for v in o.values())} seeds each)")
    else: os_ = "not run"
    r = [v for k, v in rnd.items() if k[0] == t]
    rs = f"{r[0][0]}/{r[0][1]}" if r else "not run"
    f = f"{f1[t]['f1']:.3f} ({f1[t]['episodes']} demos)" if t in f1 else "not run"
    print(f"| {t} | {e} | {full} | {os_} | {rs} | {f} |")
# demo throughput (benchmarks/demo_throughput.py, every task one after another in one run): no new task slower
# than 2x the slowest of the earlier tasks
thr = {os.path.basename(p)[len("throughput_"):-5]: load(p) for p in sorted(glob.glob(f"{OUT}/throughput_*.json"))}
thr = {t: v for t, v in thr.items() if v}
if thr:
    old = {t: v for t, v in thr.items() if t not in NEW}
    slowest = min(old, key=lambda t: old[t]["demos_per_hour_1w"]) if old else None
    print()
    print("| task | demos/hour, 1 worker | demos/hour, 2 workers | bytes per demo | vs the slowest earlier task (1 worker) |")
    print("|---|---|---|---|---|")
    for t, v in sorted(thr.items(), key=lambda kv: kv[1]["demos_per_hour_1w"]):
        rel = f"{old[slowest]['demos_per_hour_1w'] / v['demos_per_hour_1w']:.2f}x its time" if slowest else "-"
        print(f"| {t}{' (new)' if t in NEW else ''} | {v['demos_per_hour_1w']:.0f} | {v['demos_per_hour_2w']:.0f} | "
              f"{v['bytes_per_demo']:,} | {rel} |")
    if slowest:
        worst = max((t for t in thr if t in NEW), key=lambda t: old[slowest]["demos_per_hour_1w"] / thr[t]["demos_per_hour_1w"])
        r = old[slowest]["demos_per_hour_1w"] / thr[worst]["demos_per_hour_1w"]
        print(f"\nSlowest earlier task: {slowest}; slowest new task: {worst}, {r:.2f}x its time per demo "
              f"({'within' if r <= 2 else 'over'} the 2x standard).")
# the closest pair, rerun with 16 episodes per setting in interleaved rounds (throughput16/<task>_round<k>.json)
rounds = sorted(glob.glob(f"{OUT}/throughput16/place_cups_round*.json"))
for p in rounds:
    k = p.rsplit("round", 1)[1][:-5]
    a, b = load(p), load(f"{OUT}/throughput16/stack_blocks_round{k}.json")
    if a and b:
        print(f"16-episode rerun, round {k}: place_cups {a['demos_per_hour_1w']:.0f} vs stack_blocks "
              f"{b['demos_per_hour_1w']:.0f} demos/hour with 1 worker: {b['demos_per_hour_1w'] / a['demos_per_hour_1w']:.2f}x.")
