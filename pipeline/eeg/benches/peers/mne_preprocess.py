#!/usr/bin/env python3
"""MNE-Python doing what `eeg::preprocess` does, timed on the same EEGLAB files: the peer of
`cargo run --release -p eeg --example preprocess_files` (a dev tool, not a dependency).

Per file: read_raw_eeglab(preload=True) (EOG* channels typed eog, as make_mne_fixture.py does),
raw.filter(1, 20) (FIR, zero phase, firwin/hamming, auto bands), raw.resample(128) (npad auto),
set_eeg_reference('average'), Epochs(S4/S6, tmin 0, tmax 127/128 s, baseline None,
preload=True), EEG channels only -> epochs x channels x times in microvolts.

With --eeg-only the EOG channels are dropped right after reading, so MNE filters and resamples
the 27 channels that the epochs keep, as ours does (the fairest comparison; without it MNE
also filters and resamples the 3 EOG channels).

Run:  /tmp/mnevenv/bin/python pipeline/eeg/benches/peers/mne_preprocess.py [--n-jobs N] [--eeg-only] [--save DIR] FILE.set...
      (--save writes DIR/<subject>_mne_epochs.npy, float64 microvolts, for a parity check)
"""
import argparse
import os
import time

import mne
import numpy as np

UV = 1e6


def preprocess(path, n_jobs, eeg_only):
    t = [time.perf_counter()]
    raw = mne.io.read_raw_eeglab(path, preload=True, verbose="error")
    t.append(time.perf_counter())
    eog = [c for c in raw.ch_names if c.upper().startswith("EOG")]
    raw.set_channel_types({c: "eog" for c in eog})
    eeg_names = [c for c in raw.ch_names if c not in eog]
    if eeg_only:
        raw.pick(eeg_names)
    raw.filter(1.0, 20.0, n_jobs=n_jobs, verbose="error")
    t.append(time.perf_counter())
    raw.resample(128.0, n_jobs=n_jobs, verbose="error")
    t.append(time.perf_counter())
    raw.set_eeg_reference("average", verbose="error")
    events, event_id = mne.events_from_annotations(raw, verbose="error")
    wanted = {k: v for k, v in event_id.items() if k.replace(" ", "") in ("S4", "S6")}
    ep = mne.Epochs(raw, events, wanted, tmin=0.0, tmax=127 / 128, baseline=None, preload=True, verbose="error")
    data = ep.get_data(picks=eeg_names) * UV
    t.append(time.perf_counter())
    return data, np.diff(t)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="+")
    ap.add_argument("--n-jobs", type=int, default=1)
    ap.add_argument("--eeg-only", action="store_true")
    ap.add_argument("--save")
    a = ap.parse_args()
    steps = np.zeros(4)
    n_epochs = 0
    nbytes = 0
    t0 = time.perf_counter()
    for f in a.files:
        data, dt = preprocess(f, a.n_jobs, a.eeg_only)
        steps += dt
        n_epochs += data.shape[0]
        nbytes += os.path.getsize(f) + os.path.getsize(os.path.splitext(f)[0] + ".fdt")
        if a.save:
            subject = os.path.basename(f).split("_")[0]
            np.save(os.path.join(a.save, f"{subject}_mne_epochs.npy"), data)
    total = time.perf_counter() - t0
    n = len(a.files)
    print(
        f"MNE {mne.__version__}, n_jobs {a.n_jobs}{', EEG only' if a.eeg_only else ''}: {n} recordings, {n_epochs} epochs: total {total:.3f} s "
        f"({total / n:.3f} s per recording); read {steps[0]:.3f} s ({nbytes / 1e6 / steps[0]:.0f} MB/s), "
        f"filter {steps[1]:.3f} s, resample {steps[2]:.3f} s, reference+epochs {steps[3]:.3f} s"
    )


if __name__ == "__main__":
    main()
