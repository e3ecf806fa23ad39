"""Whether this checkout trains the same weights as another one: a short quick-preset training in each, compared
tensor by tensor.

    python benchmarks/same_weights.py --ref CHECKOUT [--steps 40] [--demos 2] [--set train.workers=2 ...]
                                      [--ref-set KEY=VALUE ...] [--work DIR]

Prints ONE JSON line: the number of tensors and those that differ. The demos (``--demos`` per quick task) and the
replay are built once in ``--work`` by this checkout; each training runs in its own process on its checkout's
``tgm`` (``PYTHONPATH``). ``--set`` applies to this checkout's run only (``train.workers`` is new here);
``--ref-set`` to both.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def _train(tree: str, work: Path, tag: str, overrides: list[str], steps: int) -> Path:
    code = ("import sys; from tgm.config import load_config; from tgm.train.loop import train_policy; "
            f"cfg = load_config('quick', 'full', ['train.steps={steps}', 'train.checkpoint_every={steps}', "
            f"'train.success_check_every=0', *{overrides!r}]); "
            f"train_policy(cfg, {str(work / 'replay')!r}, {str(work / tag)!r}, progress=False, "
            f"text_cache={str(work / 'text.safetensors')!r})")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tree,
                   env={**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1"})
    return work / tag / "policy" / "model.safetensors"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref", required=True)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--demos", type=int, default=2)
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--ref-set", nargs="*", default=[])
    ap.add_argument("--work", default=None)
    a = ap.parse_args()
    sys.path.insert(0, str(HERE))
    import torch
    from safetensors.torch import load_file

    from tgm.config import load_config
    from tgm.data.demos import generate_demos
    from tgm.data.replay.build import build_replay

    work = Path(a.work or tempfile.mkdtemp())
    if not (work / "replay" / "manifest.json").exists():
        cfg = load_config("quick", "full")
        generate_demos(cfg.demos.tasks, a.demos, work / "demos", workers=1, image_size=cfg.sim.image_size,
                       progress=False)
        build_replay(work / "demos", cfg.replay, work / "replay")
    mine = _train(str(HERE), work, "this", [*a.ref_set, *a.set], a.steps)
    ref = _train(str(Path(a.ref).resolve()), work, "ref", a.ref_set, a.steps)
    x, y = load_file(str(mine)), load_file(str(ref))
    differ = sorted(k for k in x if k not in y or not torch.equal(x[k], y[k]))
    print(json.dumps({"benchmark": "same_weights", "ref": str(Path(a.ref).resolve()), "steps": a.steps,
                      "set": a.set, "ref_set": a.ref_set, "tensors": len(x), "same_keys": x.keys() == y.keys(),
                      "differ": len(differ), "differing": differ[:10]}))


if __name__ == "__main__":
    main()
