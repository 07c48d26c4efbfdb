#!/usr/bin/env python3
"""Choose the MRCLAM replay's noise parameters on data that is not scored (issue #17).

The procedure, stated so that it can be repeated:
- fit window: the recording after the published 600 s window (`--start-s 600 --window-s all`;
  on Dataset 6 that is 295 s), every robot started at its ground truth there, colo protocol;
- objective, lexicographic: first the worst robot's mean NEES above 4 (none above 4 is best),
  then CoLo's mean position error;
- search: coordinate descent from `config/replay/mrclam.toml`, each parameter in turn multiplied
  by 0.5, 0.7, 1.4 and 2 (the gate probability over a fixed list), a change kept when it improves
  the objective, until a sweep changes nothing (at most four sweeps);
- then the chosen parameters are scored once on the published window (`--start-s 0
  --window-s 600`), which the search never saw.

Usage: scripts/fit-mrclam.py FLEETLOC_BINARY DATASET_DIR OUT.toml
Writes the chosen parameters to OUT.toml and prints both windows' figures for the shipped and
the chosen parameters. Needs only the Python standard library.
"""

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

SCALED = [
    "process_sigma_xy_m",
    "process_sigma_heading_deg",
    "range_sigma_m",
    "range_sigma_per_m",
    "bearing_sigma_deg",
    "v_sigma_mps",
    "v_sigma_per_mps",
    "w_sigma_rad_s",
    "w_sigma_per_rad_s",
    "w_sigma_per_mps",
]
FACTORS = [0.5, 0.7, 1.4, 2.0]
GATES = [0.95, 0.99, 0.997, 0.999]


def read_values(text):
    values = {}
    for key in SCALED + ["gate_probability"]:
        m = re.search(rf"^{key} = ([0-9.eE+-]+)", text, re.M)
        if not m:
            sys.exit(f"{key} not found in the parameters file")
        values[key] = float(m.group(1))
    return values


def write_values(text, values):
    for key, v in values.items():
        text = re.sub(rf"^{key} = [0-9.eE+-]+", f"{key} = {v:.6g}", text, flags=re.M)
    return text


def replay(binary, dataset, params_text, start_s, window):
    with tempfile.TemporaryDirectory() as d:
        params = Path(d) / "params.toml"
        report = Path(d) / "report.json"
        params.write_text(params_text)
        subprocess.run(
            [binary, "replay", "mrclam", dataset, "--protocol", "colo", "--start-s", str(start_s),
             "--window-s", window, "--params", str(params), "--report", str(report)],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        return json.loads(report.read_text())


def figures(r):
    nees = [x["score"]["nees_mean"] for x in r["robots"]]
    return {
        "mean_m": r["overall"]["mean_position_error_m"],
        "rmse_m": r["overall"]["position_rmse_m"],
        "nees": nees,
    }


def objective(f):
    return (max(0.0, max(f["nees"]) - 4.0), f["mean_m"])


def describe(name, f):
    nees = ", ".join(f"{n:.1f}" for n in f["nees"])
    return f"{name}: mean error {f['mean_m']:.3f} m, RMSE {f['rmse_m']:.3f} m, NEES {nees}"


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    binary, dataset, out = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    shipped = (Path(__file__).resolve().parent.parent / "config/replay/mrclam.toml").read_text()
    fit = lambda text: figures(replay(binary, dataset, text, 600, "all"))
    values = read_values(shipped)
    best = fit(shipped)
    print(describe("shipped, fit window", best), flush=True)
    for sweep in range(4):
        changed = False
        for key in SCALED + ["gate_probability"]:
            candidates = GATES if key == "gate_probability" else [values[key] * f for f in FACTORS]
            for c in candidates:
                trial = dict(values, **{key: c})
                f = fit(write_values(shipped, trial))
                if objective(f) < objective(best):
                    values, best, changed = trial, f, True
                    print(f"sweep {sweep + 1}: {key} = {c:.6g} -> {describe('fit window', f)}", flush=True)
        if not changed:
            break
    chosen = write_values(shipped, values)
    header = "# Chosen by scripts/fit-mrclam.py on the data after the published window (not scored).\n"
    out.write_text(header + chosen)
    print(describe("chosen, fit window", best))
    for name, text in [("shipped", shipped), ("chosen", chosen)]:
        print(describe(f"{name}, published 600 s window", figures(replay(binary, dataset, text, 0, "600"))))


if __name__ == "__main__":
    main()
