# Reads every metrics instance's TensorBoard event file with the `tensorboard` package itself
# (the reader `tensorboard --logdir` uses) and checks it against the instance's train.parquet:
# every training scalar at its step, as float32. Not a dependency and not a test: run it in a
# throwaway venv on a store that `make-paper reproduce` filled.
#
#   python3 -m venv /tmp/tb && /tmp/tb/bin/pip install tensorboard pyarrow
#   /tmp/tb/bin/python tensorboard_events.py STORE
#   tensorboard --logdir STORE/objects      # every run, named by its store key
import json, pathlib, sys

import numpy as np
import pyarrow.parquet as pq
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

TAGS = {
    "actor_loss": "train/actor_loss",
    "critic_loss": "train/critic_loss",
    "entropy_coef": "train/ent_coef",
    "entropy": "train/entropy",
    "mean_q": "train/mean_q",
    "env_return": "rollout/ep_env_return",
    "feedback_return": "rollout/ep_feedback_return",
}

store = pathlib.Path(sys.argv[1])
problems, runs, scalars, older = [], 0, 0, 0
for instance in sorted((store / "objects").iterdir()):
    manifest = json.loads((instance / "manifest.json").read_text())
    if manifest["stage"] != "metrics":
        continue
    out = instance / "out"
    if not (out / "train.parquet").exists():
        older += 1  # written by a make-paper without training scalars
        continue
    events = EventAccumulator(str(out), size_guidance={"scalars": 0})
    events.Reload()
    table = pq.read_table(out / "train.parquet").to_pydict()
    for column, tag in TAGS.items():
        want = [(s, np.float32(v)) for s, v in zip(table["timestep"], table[column]) if v is not None]
        have = [(e.step, np.float32(e.value)) for e in events.Scalars(tag)] if tag in events.Tags()["scalars"] else []
        if have != want:
            problems.append(f"{manifest['identity']}: {tag} has {len(have)} points, train.parquet {len(want)}")
        scalars += len(have)
    for tag in ("eval/mean_env_return", "eval/success_rate"):
        if tag not in events.Tags()["scalars"]:
            problems.append(f"{manifest['identity']}: no {tag}")
    runs += 1
print(f"{runs} runs, {scalars} training scalars read by tensorboard {__import__('tensorboard').__version__}"
      f" ({older} older metrics instances without them skipped)")
for p in problems:
    print("MISMATCH " + p)
sys.exit(1 if problems or runs == 0 else 0)
