#!/usr/bin/env bash
# Neural fields on a CUDA GPU: train the `test` preset and render the
# two-hole scene on the GPU, then the same on the CPU, and print time and
# PSNR (against a classical render) side by side. Offline: installs nothing.
#
#   bash scripts/device_check.sh [--cpu] [--venv PATH] [--width W --height H] [--limit S]
#
# --cpu     run the "device" column on the CPU too (tests this script where
#           there is no GPU; the output then says that CUDA was not checked)
# --venv    the venv with torch==2.13.0, gravlensx and gravlensx_neural
#           (default: the repository's .venv, else the python on PATH)
# --limit   seconds for the whole check (default 300)
#
# Exit status: 0 done; 2 bad arguments; 3 something missing (named on
# stderr: torch, its version, CUDA, the gravlensx modules); 4 the check
# failed or ran past the limit.
set -uo pipefail
cd "$(dirname "$0")/.."

cpu=0
venv=""
width=160
height=90
limit=300
while [ $# -gt 0 ]; do
  case "$1" in
    --cpu) cpu=1 ;;
    --venv) venv=${2:?--venv needs a path}; shift ;;
    --width) width=${2:?}; shift ;;
    --height) height=${2:?}; shift ;;
    --limit) limit=${2:?}; shift ;;
    -h|--help) sed -n 2,17p "$0"; exit 0 ;;
    *) echo "device_check: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done

if [ -n "$venv" ]; then
  py="$venv/bin/python"
elif [ -x .venv/bin/python ]; then
  py=.venv/bin/python
else
  py=$(command -v python3 || true)
fi
if [ -z "$py" ] || [ ! -x "$py" ]; then
  echo "device_check: missing: a python (looked for ${venv:-.venv}/bin/python and python3 on PATH)" >&2
  exit 3
fi
echo "python: $py ($("$py" -c 'import sys; print(sys.version.split()[0])'))"

# What is there, each line naming what is missing; exit 3 on the first gap.
DEVICE_CHECK_CPU=$cpu "$py" - <<'EOF' || exit 3
import os, sys
def missing(what, fix):
    print(f"device_check: missing: {what}\n  fix: {fix}", file=sys.stderr)
    sys.exit(3)
try:
    import torch
except ImportError as e:
    missing(f"torch ({e})", "install torch==2.13.0 into this venv (needs the package index, or bring its wheel)")
print(f"torch: {torch.__version__} (CUDA build {torch.version.cuda or 'none'})")
if not torch.__version__.startswith("2.13.0"):
    missing(f"torch==2.13.0 (found {torch.__version__}; gravlensx_neural links that exact libtorch)",
            "install torch==2.13.0, then rebuild with bash scripts/build_neural.sh")
cpu = os.environ["DEVICE_CHECK_CPU"] == "1"
if torch.cuda.is_available():
    print(f"CUDA: {torch.cuda.device_count()} device(s), {torch.cuda.get_device_name(0)}")
elif cpu:
    print("CUDA: not available; --cpu given, so the device column runs on the CPU (CUDA NOT checked)")
else:
    why = "a CPU-only torch build" if torch.version.cuda is None else (
        f"torch sees no GPU (driver or CUDA_VISIBLE_DEVICES={os.environ.get('CUDA_VISIBLE_DEVICES', 'unset')})")
    missing(f"a CUDA device: {why}", "run on a machine with an NVIDIA GPU and driver, or pass --cpu to test the script")
try:
    import gravlensx
except ImportError as e:
    missing(f"the gravlensx package ({e})", "pip install . (or maturin develop --release) in this venv")
try:
    import gravlensx_neural
except ImportError as e:
    missing(f"the gravlensx_neural module ({e})", "bash scripts/build_neural.sh VENV, or pip install its wheel from build/wheel")
if not cpu and not gravlensx_neural.cuda_available():
    missing("CUDA in gravlensx_neural (torch sees a GPU, the module's libtorch does not)",
            "rebuild gravlensx_neural against this torch: bash scripts/build_neural.sh VENV")
print(f"gravlensx {gravlensx.__version__ if hasattr(gravlensx, '__version__') else ''} and gravlensx_neural {gravlensx_neural.__version__}: found")
EOF

device=cuda
[ "$cpu" = 1 ] && device=cpu
echo "running: test preset, two_black_holes ${width}x${height}, device column on $device, limit ${limit}s"
DEVICE_CHECK_DEVICE=$device DEVICE_CHECK_W=$width DEVICE_CHECK_H=$height \
  timeout "$limit" "$py" - <<'EOF'
import os, sys, time
import gravlensx
import gravlensx.neural as neural
from gravlensx.tools.metrics import psnr
dev = os.environ["DEVICE_CHECK_DEVICE"]
w, h = int(os.environ["DEVICE_CHECK_W"]), int(os.environ["DEVICE_CHECK_H"])
scene = gravlensx.load_scene("examples/two_black_holes.json")
cam = dict(scene["camera"], width=w, height=h)
t = time.perf_counter()
ref = gravlensx.render(scene, cam, passes=["combined"], sampling="full")["combined"]
print(f"classical reference (adaptive, full): {time.perf_counter() - t:.1f} s", flush=True)
rows = []
for label, device in (("device", dev), ("cpu", "cpu")):
    t = time.perf_counter()
    fields = neural.train(scene, preset="test", device=device)
    train_s = time.perf_counter() - t
    row = {"run": f"{label} ({device})", "train s": train_s}
    for fallback in (False, True):
        t = time.perf_counter()
        out = fields.render(scene, cam, passes=["combined"], fallback=fallback)
        row["fallback" if fallback else "alone"] = (time.perf_counter() - t, psnr(out["combined"], ref))
        if fallback:
            row["flagged"] = out.stats["flagged"] / max(out.stats["traced"], 1)
    rows.append(row)
    print(f"{row['run']}: trained in {train_s:.1f} s", flush=True)
print()
print("| run | train s | render s (alone / fallback) | PSNR dB (alone / fallback) | flagged |")
print("|---|---|---|---|---|")
for r in rows:
    a, f = r["alone"], r["fallback"]
    print(f"| {r['run']} | {r['train s']:.1f} | {a[0]:.2f} / {f[0]:.2f} | {a[1]:.2f} / {f[1]:.2f} | {100 * r['flagged']:.1f} % |")
if dev == "cpu":
    print("\nCUDA was NOT checked (--cpu): both columns ran on the CPU.")
EOF
rc=$?
if [ $rc -eq 124 ]; then
  echo "device_check: ran past the limit of ${limit}s" >&2
  exit 4
elif [ $rc -ne 0 ]; then
  echo "device_check: the check failed (exit $rc)" >&2
  exit 4
fi
