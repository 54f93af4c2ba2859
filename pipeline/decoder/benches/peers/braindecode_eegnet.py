"""braindecode's EEGNet beside ours, on the same LOSO fold, and a PyTorch load check of our weights.

The PyTorch side of the decoder's side-by-side numbers (issue #4). Not a dependency of
make-paper: run it in a throwaway venv.

    python3 -m venv /tmp/sb3 && /tmp/sb3/bin/pip install torch braindecode safetensors pyarrow
    PY=/tmp/sb3/bin/python; S=/tmp/mpq3/.make-paper      # a store the quick profile filled
    B=pipeline/decoder/benches/peers/braindecode_eegnet.py
    $PY $B fold --store $S --heldout s02 --threads 2     # train the fold to early stop: BA, AUC, s/epoch
    $PY $B time --store $S --heldout s02 --threads 1 2   # 3 training epochs + inference per thread count
    $PY $B load --store $S --heldout s02                 # our weights in PyTorch vs our bank.parquet

`--store` + `--heldout` find the complete `decoder[sXX]` instance in the store's objects/ (by its
manifest.json; `--key` picks one when several are there) and through its recorded inputs the
held-out and training subjects' `epochs.parquet` (the preprocess outputs), beside its
weights.safetensors and bank.parquet; the fold's parameters are the instance's own.
Without a store, pass `--epochs FILE...` (every subject's epochs table; the held-out one is picked by
its `subject` column) and, for `load`, `--weights` and `--bank`. Every command prints one JSON
object on stdout (and `--json PATH` writes it too); progress goes to stderr.

Epochs tables: the schema of schemas/epochs.arrow.json (subject, epoch, trial, label,
onset_sample, data), `data` channel-major (data[c * n_times + t], microvolts) as a List or a
FixedSizeList of float32; the onset column may be named `onset_sample` or `event_sample` (it is not
used); channels, n_times and sfreq come from the `eeg.*` schema metadata.

The fold, as pipeline/decoder/src/train.rs builds it, with the quick profile's parameters
(pipeline/profiles/quick.toml [decoder]): batch 64, at most 30 epochs, patience 8 on the validation
loss (the best epoch's weights are kept), Adam lr 1e-3, dropout 0.25, validation fraction 0.2,
class weights n / (2 n_class) of the training split, seed 2024. Training subjects are pooled in
the stage's order (sorted ids). The split is ours in rule but not in draw: for every training
subject and class, round(0.2 n) epochs (half away from zero, as Rust's `round`) go to
validation, chosen by numpy's `default_rng(seed)` instead of our ChaCha8 stream, so the sizes
(4,400 / 1,100 at 500 epochs per subject) match and the members do not. The loss is ours: the
class weight of each sample times its cross-entropy, summed and divided by the batch size
(Keras' sum_over_batch_size; PyTorch's `CrossEntropyLoss(weight=)` would divide by the summed
weights instead); the validation loss is the same over the whole split. Each epoch shuffles the
training split (numpy, not ChaCha8) and keeps the last, smaller batch. A plain PyTorch loop, not
skorch's `EEGClassifier`, so the times are the network's and the optimiser's. `torch.optim.Adam`
keeps PyTorch's epsilon 1e-8 added to the bias-corrected sqrt(v); ours is Keras' (1e-7 added to
sqrt(v), bias correction folded into the step size). Seconds per epoch count the optimisation
pass only (batching, forward, backward, Adam), as our `epoch_seconds` do, not the validation
forward. Inference: eval mode, `torch.inference_mode()`, batches of 256 as ours.

glibc's malloc: our `decoder::tune_allocator` sets M_MMAP_THRESHOLD 256 MiB and M_TRIM_THRESHOLD
512 MiB in-process, so the step's megabyte buffers are not fresh mmaps. PyTorch on CPU gains as
much from it: run this script with `MALLOC_MMAP_THRESHOLD_=268435456
MALLOC_TRIM_THRESHOLD_=536870912` in the environment for the like-for-like numbers (measured here:
3.7 -> 2.7 s per 1-thread epoch, inference 3,100 -> 5,600 epochs/s); without them PyTorch runs on
glibc's dynamic threshold, which a large free (the validation forward of `fold`, 256-epoch batches)
raises on the way, so `fold`'s epochs after the first are faster than `time`'s. The output's
`malloc_env` says which were set.

braindecode 1.8.1's `EEGNet` (`EEGNetv4` in older releases; 1.8.1 has no such alias) against ours (the crate docs of
pipeline/decoder/src/lib.rs), both EEGNet-8,2 with kernel 64, separable (1, 16), average pools
4 and 8, ELU, dropout 0.25, batch norm eps 1e-3 and momentum 0.01 (PyTorch's convention; Keras'
0.99):
- padding: braindecode pads symmetrically, K // 2 on both sides, so the temporal conv gives
  T + 1 = 129 samples (pooled to 32, the last one dropped) and the separable depthwise conv 33
  (pooled to 4); ours is Keras' 'same', (K - 1) / 2 left and the rest right (31 / 32 and 7 / 8),
  T samples throughout. The receptive fields are shifted by one sample; sizes after pooling
  agree (16 x 4 features).
- max-norm: braindecode's `conv_spatial` (and the dense layer, with
  `final_layer_with_constraint=True`) is a `MaxNormParametrize`: the stored weight is free and
  `renorm(2, dim=0, maxnorm)` is applied in every forward, so gradients flow through the
  renormalisation; ours (Keras) projects the weights after each optimiser step. The norms are the
  same (per depthwise filter over the electrodes: 1; per dense unit over its 64 inputs: 0.25).
- classifier: braindecode's default (`final_layer_with_constraint=False`, deprecated in 1.8 with
  a warning) is a Conv2d(16, 2, (1, 4)) with bias and no max-norm; `--head linear` (the default
  here, nearer to ours) is Flatten + `LinearWithConstraint(64, 2, max_norm=0.25)`. Logits out in
  both; p_error = softmax[:, 1] here, as ours.
- batch norm: PyTorch keeps the unbiased batch variance in `running_var`, Keras (ours) the
  biased one (a factor n / (n - 1), n ~ 8,000-220,000 values per channel and batch).
- initialisation: braindecode Xavier-uniform on `conv_spatial`, PyTorch's default
  (Kaiming-uniform, a = sqrt(5)) on the other convs and the dense layer, zero biases, BN weight 1;
  ours Glorot-uniform with Keras' fans everywhere.

Load check (`load`): our weights.safetensors go into (a) the minimal PyTorch EEGNet of the crate
docs (`DocEEGNet` below, verbatim: its `state_dict()` names and shapes are the file's, loaded with
strict=True), and (b) braindecode's `EEGNet`, with the names mapped (bn1 -> bnorm_temporal,
bn2 -> bnorm_1, bn3 -> bnorm_2, conv_spatial.weight ->
conv_spatial.parametrizations.weight.original, classifier -> final_layer.linearconstraint or,
reshaped to (2, 16, 1, 4), final_layer.conv_classifier) and its two padded convs given Keras'
asymmetric padding through forward pre-hooks (module layout and names unchanged), and once more
without that padding fix to show what the one-sample shift does. Each runs in eval mode on the
held-out subject's epochs and its softmax[:, 1] is compared with bank.parquet's p_error (ours is
softmax[:, 1] of the two logits too: `softmax_rows` in pipeline/decoder/src/model.rs).
"""

import argparse
import copy
import json
import math
import os
import sys
import time
import warnings

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
import torch.nn as nn
import torch.nn.functional as F

QUICK = dict(
    batch_size=64,
    max_epochs=30,
    patience=8,
    learning_rate=1e-3,
    validation_fraction=0.2,
    dropout=0.25,
    seed=2024,
    class_weights=True,
)


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def load_average():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


# ---------------------------------------------------------------- inputs


def read_epochs(path):
    """One subject's epochs table -> dict(subject, X (n, C, T) float32, y (n,) int64, channels, sfreq)."""
    t = pq.read_table(path)
    md = {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()}
    channels = json.loads(md["eeg.channels"])
    n_times = int(md["eeg.n_times"])
    sfreq = float(md["eeg.sfreq"])
    names = t.column_names
    for need in ("subject", "label", "data"):
        if need not in names:
            raise SystemExit(f"{path}: column {need} missing (columns: {names})")
    onset = next((c for c in ("onset_sample", "event_sample") if c in names), None)
    if onset is None:
        raise SystemExit(f"{path}: neither onset_sample nor event_sample is a column")
    n = t.num_rows
    per = len(channels) * n_times
    data = t.column("data").combine_chunks()
    ty = data.type
    if not (pa.types.is_list(ty) or pa.types.is_large_list(ty) or pa.types.is_fixed_size_list(ty)):
        raise SystemExit(f"{path}: data has type {ty}, expected a list of float32")
    if pa.types.is_fixed_size_list(ty):
        if ty.list_size != per:
            raise SystemExit(f"{path}: data rows hold {ty.list_size} values, expected {per}")
    else:
        lengths = pc.list_value_length(data).to_numpy(zero_copy_only=False)
        if n and not (lengths == per).all():
            raise SystemExit(f"{path}: data rows of {set(lengths.tolist())} values, expected {per}")
    flat = data.flatten()  # honours list offsets and slicing for both list kinds
    X = np.array(flat.to_numpy(zero_copy_only=False), dtype=np.float32).reshape(n, len(channels), n_times)  # a writable copy
    subjects = set(t.column("subject").to_pylist())
    if len(subjects) != 1:
        raise SystemExit(f"{path}: {len(subjects)} subjects in one epochs table")
    y = t.column("label").to_numpy().astype(np.int64)
    if not np.isin(y, [0, 1]).all():
        raise SystemExit(f"{path}: labels other than 0 and 1")
    return dict(subject=subjects.pop(), X=np.ascontiguousarray(X), y=y, channels=channels,
                sfreq=sfreq, n_times=n_times, onset_column=onset, path=str(path))


def resolve(args):
    """-> (heldout epochs, [training epochs], weights path or None, bank path or None, params)"""
    params = dict(QUICK)
    weights = bank = None
    if args.store:
        if not args.heldout:
            raise SystemExit("--store needs --heldout")
        d = find_decoder(args.store, args.heldout, args.key)
        objects = os.path.join(args.store, "objects")
        held_file, train_files = None, []
        for inp in d["inputs"]:
            f = os.path.join(objects, inp["key"], "out", "epochs.parquet")
            if inp["role"] == "heldout":
                held_file = f
            elif inp["role"].startswith("train/"):
                train_files.append((inp["role"][len("train/"):], f))
        train_files.sort()
        held = read_epochs(held_file)
        train = [read_epochs(f) for _, f in train_files]
        weights = os.path.join(d["dir"], "out", "weights.safetensors")
        bank = os.path.join(d["dir"], "out", "bank.parquet")
        params.update({k: v for k, v in d["params"]["decoder"].items() if k in params})
    else:
        if not args.epochs:
            raise SystemExit("give --store and --heldout, or --epochs FILE...")
        allx = sorted((read_epochs(f) for f in args.epochs), key=lambda e: e["subject"])
        heldout = args.heldout or allx[0]["subject"]
        held = next((e for e in allx if e["subject"] == heldout), None)
        if held is None:
            raise SystemExit(f"no epochs of {heldout} among --epochs")
        train = [e for e in allx if e["subject"] != heldout]
    weights = args.weights or weights
    bank = args.bank or bank
    for e in train:
        if e["channels"] != held["channels"] or e["n_times"] != held["n_times"] or e["sfreq"] != held["sfreq"]:
            raise SystemExit(f"{e['subject']} has another montage or epoch length than {held['subject']}")
    if args.max_epochs:
        params["max_epochs"] = args.max_epochs
    if args.patience:
        params["patience"] = args.patience
    return held, train, weights, bank, params


def find_decoder(store, heldout, key=None):
    """The complete decoder[heldout] instance in the store's objects/ (its manifest.json, plus
    dir). Read directly, not through `make-paper inspect`, which only finds the instance whose key
    the binary's current code gives. Several (other profiles, older code): --key picks one by key
    prefix, else the latest finished."""
    objects = os.path.join(store, "objects")
    found = []
    for k in sorted(os.listdir(objects)):
        mf = os.path.join(objects, k, "manifest.json")
        if not os.path.isfile(mf):
            continue
        with open(mf) as f:
            m = json.load(f)
        if m.get("identity") == f"decoder[{heldout}]" and m.get("status") == "complete" and (
                key is None or m["key"].startswith(key)):
            m["dir"] = os.path.join(objects, k)
            found.append(m)
    if not found:
        raise SystemExit(f"no complete decoder[{heldout}] in {objects}" + (f" with key {key}..." if key else ""))
    found.sort(key=lambda m: m.get("finished_at", ""))
    if len(found) > 1:
        log(f"{len(found)} decoder[{heldout}] instances; using the latest, key {found[-1]['key'][:12]} "
            f"(others: {', '.join(m['key'][:12] for m in found[:-1])}; --key picks one)")
    log(f"decoder[{heldout}] key {found[-1]['key'][:12]}, params {json.dumps(found[-1]['params']['decoder'])}")
    return found[-1]


def rust_round(x):
    return int(math.floor(x + 0.5))


def split(train, params):
    """Pooled X, y and the stratified per-subject train / validation indices (our rule, numpy draw)."""
    X = np.concatenate([e["X"] for e in train])
    y = np.concatenate([e["y"] for e in train])
    rng = np.random.default_rng(params["seed"])
    tr, va, base = [], [], 0
    for e in train:
        for c in (0, 1):
            idx = np.flatnonzero(e["y"] == c) + base
            rng.shuffle(idx)
            n_val = rust_round(len(idx) * params["validation_fraction"])
            va.append(idx[:n_val])
            tr.append(idx[n_val:])
        base += len(e["y"])
    tr, va = np.sort(np.concatenate(tr)), np.sort(np.concatenate(va))
    n0, n1 = int((y[tr] == 0).sum()), int((y[tr] == 1).sum())
    cw = [(n0 + n1) / (2 * n0), (n0 + n1) / (2 * n1)] if params["class_weights"] else [1.0, 1.0]
    return X, y, tr, va, np.array(cw, dtype=np.float32)


# ---------------------------------------------------------------- models


def braindecode_eegnet(n_chans, n_times, sfreq, dropout, head):
    from braindecode.models import EEGNet

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return EEGNet(
            n_chans=n_chans, n_outputs=2, n_times=n_times, F1=8, D=2,
            kernel_length=int(round(sfreq / 2)), depthwise_kernel_length=16,
            pool1_kernel_size=4, pool2_kernel_size=8, pool_mode="mean", drop_prob=dropout,
            batch_norm_momentum=0.01, batch_norm_eps=1e-3, conv_spatial_max_norm=1,
            final_layer_with_constraint=(head == "linear"), norm_rate=0.25,
        )


class DocEEGNet(nn.Module):
    """The PyTorch module of pipeline/decoder/src/lib.rs's docs, verbatim."""

    def __init__(self, C=27, T=128):
        super().__init__()
        self.conv_temporal = nn.Conv2d(1, 8, (1, 64), bias=False)
        self.bn1 = nn.BatchNorm2d(8, eps=1e-3, momentum=0.01)
        self.conv_spatial = nn.Conv2d(8, 16, (C, 1), groups=8, bias=False)
        self.bn2 = nn.BatchNorm2d(16, eps=1e-3, momentum=0.01)
        self.conv_separable_depth = nn.Conv2d(16, 16, (1, 16), groups=16, bias=False)
        self.conv_separable_point = nn.Conv2d(16, 16, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(16, eps=1e-3, momentum=0.01)
        self.classifier = nn.Linear(16 * (T // 32), 2)

    def forward(self, x):  # x: (N, 1, C, T), microvolts
        x = self.bn1(self.conv_temporal(F.pad(x, (31, 32))))
        x = F.elu(self.bn2(self.conv_spatial(x)))
        x = F.dropout(F.avg_pool2d(x, (1, 4)), 0.25, self.training)
        x = self.conv_separable_point(self.conv_separable_depth(F.pad(x, (7, 8))))
        x = F.dropout(F.avg_pool2d(F.elu(self.bn3(x)), (1, 8)), 0.25, self.training)
        return self.classifier(x.flatten(1))  # logits; softmax[:, 1] is p_error


def keras_same_padding(model):
    """Gives braindecode's two padded convs Keras' asymmetric 'same' padding, keeping names."""
    for name in ("conv_temporal", "conv_separable_depth"):
        conv = getattr(model, name)
        k = conv.kernel_size[1]
        conv.padding = (0, 0)
        left, right = (k - 1) // 2, k - 1 - (k - 1) // 2
        conv.register_forward_pre_hook(lambda m, inp, l=left, r=right: (F.pad(inp[0], (l, r)),))
    return model


def ours_to_braindecode(sd, model):
    """Our state_dict names -> braindecode EEGNet's (shapes as braindecode wants them)."""
    bn = {"bn1": "bnorm_temporal", "bn2": "bnorm_1", "bn3": "bnorm_2"}
    target = model.state_dict()
    out = {}
    for k, v in sd.items():
        head, _, rest = k.partition(".")
        if head in bn:
            nk = f"{bn[head]}.{rest}"
        elif k == "conv_spatial.weight":
            nk = "conv_spatial.parametrizations.weight.original"
        elif head == "classifier":
            if "final_layer.linearconstraint.bias" in target:
                nk = ("final_layer.linearconstraint.parametrizations.weight.original"
                      if rest == "weight" else "final_layer.linearconstraint.bias")
            else:
                nk = f"final_layer.conv_classifier.{rest}"
        else:
            nk = k
        if nk not in target:
            raise SystemExit(f"no braindecode tensor for {k} (tried {nk})")
        out[nk] = v.reshape(target[nk].shape)
    return out


# ---------------------------------------------------------------- training and inference


def predict(model, X, batch=256):
    """(softmax[:, 1], logits) in eval mode."""
    model.eval()
    outs = []
    with torch.inference_mode():
        for i in range(0, len(X), batch):
            outs.append(model(torch.from_numpy(X[i:i + batch])))
    logits = torch.cat(outs)
    return torch.softmax(logits, dim=1)[:, 1].numpy(), logits.numpy()


def weighted_loss(logits, y, cw):
    nll = F.cross_entropy(logits, y, reduction="none")
    return (cw[y] * nll).sum() / len(y)


def balanced_accuracy(y, p, thr=0.5):
    pred = p >= thr
    tpr = float((pred & (y == 1)).sum() / max((y == 1).sum(), 1))
    tnr = float((~pred & (y == 0)).sum() / max((y == 0).sum(), 1))
    return (tpr + tnr) / 2, tpr, tnr


def auc(y, p):
    from sklearn.metrics import roc_auc_score

    return float(roc_auc_score(y, p))


def train_epochs(model, opt, X, y, tr, cw, params, n_epochs, rng, va=None, patience=None, tag=""):
    """Trains up to n_epochs (early stopping when va is given). -> (epoch seconds, curve, best state, best epoch)"""
    bs = params["batch_size"]
    cw_t = torch.from_numpy(cw)
    secs, curve = [], []
    best, best_state, best_epoch, wait = math.inf, None, 0, 0
    for epoch in range(1, n_epochs + 1):
        model.train()
        order = rng.permutation(tr)
        loss_sum = 0.0
        t0 = time.perf_counter()
        for b in range(0, len(order), bs):
            idx = order[b:b + bs]
            xb, yb = torch.from_numpy(X[idx]), torch.from_numpy(y[idx])
            loss = weighted_loss(model(xb), yb, cw_t)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_sum += loss.item() * len(idx)
        secs.append(time.perf_counter() - t0)
        row = dict(epoch=epoch, train_loss=loss_sum / len(order), seconds=round(secs[-1], 3))
        if va is not None:
            pv, lv = predict(model, X[va])
            with torch.no_grad():
                vl = float(weighted_loss(torch.from_numpy(lv), torch.from_numpy(y[va]), cw_t))
            row.update(val_loss=vl, val_balanced_accuracy=balanced_accuracy(y[va], pv)[0], val_auc=auc(y[va], pv))
            if vl < best:
                best, best_epoch, wait = vl, epoch, 0
                best_state = copy.deepcopy(model.state_dict())
            else:
                wait += 1
        curve.append(row)
        log(f"{tag} epoch {epoch}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items() if k != "epoch"))
        if va is not None and wait >= patience:
            break
    return secs, curve, best_state, best_epoch


def inference_rate(model, X, min_seconds=2.0, batch=256):
    predict(model, X[:batch], batch)  # warm-up
    n, t0 = 0, time.perf_counter()
    while True:
        predict(model, X, batch)
        n += len(X)
        dt = time.perf_counter() - t0
        if dt >= min_seconds:
            return n / dt


# ---------------------------------------------------------------- commands


def cmd_fold(args):
    held, train, _, _, params = resolve(args)
    torch.set_num_threads(args.threads[0])
    torch.manual_seed(params["seed"])
    X, y, tr, va, cw = split(train, params)
    model = braindecode_eegnet(X.shape[1], X.shape[2], held["sfreq"], params["dropout"], args.head)
    opt = torch.optim.Adam(model.parameters(), lr=params["learning_rate"])
    load0 = load_average()
    t0 = time.perf_counter()
    secs, curve, best_state, best_epoch = train_epochs(
        model, opt, X, y, tr, cw, params, params["max_epochs"], np.random.default_rng(params["seed"] + 3),
        va=va, patience=params["patience"], tag=f"{held['subject']} {args.threads[0]}t")
    total = time.perf_counter() - t0
    model.load_state_dict(best_state)
    p, _ = predict(model, held["X"])
    ba, tpr, tnr = balanced_accuracy(held["y"], p)
    return dict(
        command="fold", model=f"braindecode {__import__('braindecode').__version__} EEGNet (head {args.head})",
        torch=torch.__version__, heldout=held["subject"], train_subjects=[e["subject"] for e in train],
        params=params, threads=args.threads[0], n_train=int(len(tr)), n_val=int(len(va)), class_weight=cw.tolist(),
        best_epoch=best_epoch, epochs_trained=len(curve), best_val_loss=curve[best_epoch - 1]["val_loss"],
        heldout_balanced_accuracy=ba, heldout_tpr=tpr, heldout_tnr=tnr, heldout_auc=auc(held["y"], p),
        seconds_per_epoch_mean=float(np.mean(secs)), seconds_per_epoch_median=float(np.median(secs)),
        total_seconds=total, loadavg_before=load0, loadavg_after=load_average(), curve=curve)


def cmd_time(args):
    held, train, _, _, params = resolve(args)
    X, y, tr, va, cw = split(train, params)
    rows = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        torch.manual_seed(params["seed"])
        model = braindecode_eegnet(X.shape[1], X.shape[2], held["sfreq"], params["dropout"], args.head)
        opt = torch.optim.Adam(model.parameters(), lr=params["learning_rate"])
        load0 = load_average()
        secs, _, _, _ = train_epochs(model, opt, X, y, tr, cw, params, args.time_epochs,
                                     np.random.default_rng(params["seed"] + 3), tag=f"time {threads}t")
        rate = inference_rate(model, held["X"])
        rows.append(dict(threads=threads, epochs=args.time_epochs, n_train=int(len(tr)),
                         seconds_per_epoch=[round(s, 3) for s in secs],
                         seconds_per_epoch_median=float(np.median(secs)),
                         inference_epochs_per_s=rate, loadavg_before=load0, loadavg_after=load_average()))
        log(json.dumps(rows[-1]))
    return dict(command="time", model=f"braindecode {__import__('braindecode').__version__} EEGNet (head {args.head})",
                torch=torch.__version__, heldout=held["subject"], batch_size=params["batch_size"],
                inference_batch=256, rows=rows)


def cmd_load(args):
    from safetensors import safe_open
    from safetensors.torch import load_file

    held, _, weights, bank_path, _ = resolve(args)
    if not weights or not bank_path:
        raise SystemExit("load needs the decoder's weights and bank (--store/--heldout, or --weights and --bank)")
    torch.set_num_threads(args.threads[0])
    with safe_open(weights, "pt") as f:
        meta = f.metadata()
    sd = load_file(weights)
    bank = pq.read_table(bank_path)
    order = np.argsort(bank.column("epoch").to_numpy())
    p_bank = bank.column("p_error").to_numpy()[order]
    if not (bank.column("label").to_numpy()[order] == held["y"]).all():
        raise SystemExit("the bank's labels are not the held-out epochs' labels")
    C, T = held["X"].shape[1], held["X"].shape[2]
    res = dict(command="load", weights=weights, bank=bank_path, metadata=meta,
               tensors={k: "x".join(map(str, v.shape)) or "scalar" for k, v in sorted(sd.items())}, n_epochs=int(len(p_bank)))

    doc = DocEEGNet(C, T)
    missing, unexpected = doc.load_state_dict(sd, strict=False)
    res["doc_module_missing"], res["doc_module_unexpected"] = list(missing), list(unexpected)
    doc.load_state_dict(sd, strict=True)
    p_doc, _ = predict(doc, held["X"][:, None])
    res["doc_module_max_abs_diff"] = float(np.abs(p_doc - p_bank).max())

    for head in ("linear", "conv"):
        for keras_pad in (True, False):
            bd = braindecode_eegnet(C, T, held["sfreq"], 0.25, head)
            if keras_pad:
                keras_same_padding(bd)
            bd.load_state_dict(ours_to_braindecode(sd, bd), strict=True)
            p_bd, _ = predict(bd, held["X"])
            key = f"braindecode_{head}_head_{'keras_padding' if keras_pad else 'own_padding'}"
            res[key + "_max_abs_diff"] = float(np.abs(p_bd - p_bank).max())
            res[key + "_balanced_accuracy"] = balanced_accuracy(held["y"], p_bd)[0]
    res["bank_balanced_accuracy"] = balanced_accuracy(held["y"], p_bank)[0]
    res["doc_module_balanced_accuracy"] = balanced_accuracy(held["y"], p_doc)[0]
    res["p_error"] = "softmax(logits)[:, 1]"
    if args.fixture:
        write_fixture(args.fixture, doc, sd, C, T)
        res["fixture"] = args.fixture
    return res


def fixture_input(n, C, T):
    """Deterministic inputs the Rust test rebuilds: (1 + 2 i) sin(0.05 (t + 1) (c + 1) + 0.7 i) + 3 cos(0.3 t + c) uV."""
    i, c, t = np.meshgrid(np.arange(n), np.arange(C), np.arange(T), indexing="ij")
    x = (1.0 + 2.0 * i) * np.sin(0.05 * (t + 1) * (c + 1) + 0.7 * i) + 3.0 * np.cos(0.3 * t + c)
    return x.astype(np.float32)


def write_fixture(path, doc, sd, C, T, n=8):
    """PyTorch's eval-mode logits of our weights on fixture_input: a JSON the decoder's test reads."""
    x = fixture_input(n, C, T)
    p, logits = predict(doc, x[:, None])
    with open(path, "w") as f:
        json.dump(dict(
            about="PyTorch eval-mode output of DocEEGNet with weights.safetensors beside this file, on "
                  "x[i, c, t] = (1 + 2 i) sin(0.05 (t + 1) (c + 1) + 0.7 i) + 3 cos(0.3 t + c) (float64, then f32); "
                  "written by pipeline/decoder/benches/peers/braindecode_eegnet.py load --fixture",
            torch=torch.__version__, n=n, n_channels=C, n_times=T,
            logits=[[float(v) for v in r] for r in logits], p_error=[float(v) for v in p]), f, indent=1)
        f.write("\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("command", choices=["fold", "time", "load"])
    ap.add_argument("--store", help="make-paper store (e.g. /tmp/mpq3/.make-paper)")
    ap.add_argument("--heldout", help="held-out subject, e.g. s02")
    ap.add_argument("--key", help="with --store: the decoder instance's key (a prefix), when there are several")
    ap.add_argument("--epochs", nargs="*", help="epochs Parquet files (instead of --store)")
    ap.add_argument("--weights", help="our weights.safetensors (load)")
    ap.add_argument("--bank", help="our bank.parquet (load)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1], help="torch.set_num_threads; time takes several")
    ap.add_argument("--head", choices=["linear", "conv"], default="linear",
                    help="braindecode classifier: linear = final_layer_with_constraint=True (max-norm 0.25), conv = its default")
    ap.add_argument("--max-epochs", type=int, help="override the profile's max_epochs (fold)")
    ap.add_argument("--patience", type=int, help="override the profile's patience (fold)")
    ap.add_argument("--time-epochs", type=int, default=3, help="training epochs timed per thread count (time)")
    ap.add_argument("--fixture", help="load: also write the Rust test's fixture JSON here")
    ap.add_argument("--json", help="also write the result here")
    args = ap.parse_args()
    torch.set_num_interop_threads(1)
    res = dict(fold=cmd_fold, time=cmd_time, load=cmd_load)[args.command](args)
    res["host_cpus"] = os.cpu_count()
    res["malloc_env"] = {k: os.environ[k] for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_") if k in os.environ}
    text = json.dumps(res, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
