#!/usr/bin/env bash
# GPU check (issue 11): a few minutes on a machine with a CUDA GPU. For every installed FF3D family, the backend
# latency of one 10-view call (query + 9 references; paper Table 3) with `bench perf ff3d` — real weights when
# they are found (see `bench plugins`), otherwise random initialisation (latency does not depend on weight
# values; the table's "weights" column says which) — then the real-package adapter tests of the installed
# families (tests/plugins/ff3d/test_upstream.py) and the offline pipeline's GPU path: effnet-gem on CUDA, checked against
# its CPU descriptors. Writes everything under ${OUT:-gpu-check}/.
#   usage: bash benchmarks/gpu_check.sh   (after: pip install -e '.[test,da3]'; pip install --no-deps depth-anything-3)
set -uo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-gpu-check}"
mkdir -p "$OUT"
{
  date -u
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null || echo "nvidia-smi: none"
  python -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'available', torch.cuda.is_available())"
} | tee "$OUT/machine.txt"

python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" || { echo "no CUDA GPU: nothing to check"; exit 1; }

rc=0
# opencv-sfm (CPU-only, the offline default) as the reference line
bench perf ff3d --ff3d opencv-sfm --repeat 3 --json "$OUT/ff3d-opencv-sfm.json" | tee "$OUT/ff3d-opencv-sfm.txt" || rc=1
if python -c "import depth_anything_3" 2>/dev/null; then
  for preset in da3-small da3-base da3-large da3-giant da3-giant-rays; do
    status=$(bench plugins | awk -v p="$preset" '$1 == "ff3d" && $2 == p {print $5}')
    if [ "$status" = "ready" ]; then extra=(); else extra=(--set ff3d.random_init=true); fi
    timeout 240 bench perf ff3d --ff3d "$preset" --repeat 5 "${extra[@]}" --json "$OUT/ff3d-$preset.json" \
      | tee "$OUT/ff3d-$preset.txt" || { echo "$preset: failed or timed out"; rc=1; }
  done
else
  echo "depth-anything-3 not installed: DA3 skipped" | tee -a "$OUT/skipped.txt"
fi
# the GitHub-installed families (VGGT, π³/π³-X, MapAnything, Fast3R, DUSt3R, ZipMap) whose package is here:
# "ready" (weights found) → real weights; else random init where the architecture is known without its
# config.json (VGGT, π³, π³-X, ZipMap) — the others are skipped with the reason
python - <<'PY' > "$OUT/hub-plan.txt"
import importlib.util
from topobench.harness.host.registry import get_registry
from topobench.plugins.ff3d.catalog import HUB_PRESETS
reg = get_registry()
for p, preset in HUB_PRESETS.items():
    if importlib.util.find_spec(preset.package) is None:
        print(p, "no-package")
    elif reg.get("ff3d", p).status_text() == "ready":
        print(p, "weights")
    else:
        print(p, "random" if preset.random_config is not None else "no-config")
PY
while read -r preset plan; do
  case "$plan" in
    weights) extra=() ;;
    random) extra=(--set ff3d.random_init=true) ;;
    no-package) echo "$preset: package not installed, skipped" | tee -a "$OUT/skipped.txt"; continue ;;
    *) echo "$preset: no weights and no known config.json for a random build, skipped" | tee -a "$OUT/skipped.txt"; continue ;;
  esac
  timeout 240 bench perf ff3d --ff3d "$preset" --repeat 3 "${extra[@]}" --json "$OUT/ff3d-$preset.json" \
    | tee "$OUT/ff3d-$preset.txt" || { echo "$preset: failed or timed out"; rc=1; }
done < "$OUT/hub-plan.txt"

# the real-package checks (issue 21; tests/plugins/ff3d/test_upstream.py): every installed family's adapter against the
# package's own loader and post-processing (random init, shortened networks, CPU); a family whose package is
# absent is skipped with the reason (-rs lists them). MapAnything offline needs TORCH_HOME with
# hub/facebookresearch_dinov2_main (README "Verified against upstream").
FF3D_UPSTREAM_OUT="$OUT/ff3d-upstream" timeout 1800 python -m pytest -q -m slow -rs -p no:cacheprovider tests/plugins/ff3d/test_upstream.py 2>&1 \
  | tee "$OUT/ff3d-upstream-tests.txt"
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "ff3d upstream tests: failed or timed out"; rc=1; }

# the offline pipeline's GPU path: effnet-gem descriptors on CUDA equal the CPU ones
python - <<'PY' | tee "$OUT/effnet-gem-cuda.txt" || rc=1
import time
import numpy as np
import torch
from topobench.harness.host.registry import get_registry
from topobench.testing import rendered_view_set

images = rendered_view_set(16)[0]
reg = get_registry()
cpu = reg.create("descriptor", "effnet-gem", device="cpu").describe(images)
gpu_model = reg.create("descriptor", "effnet-gem", device="cuda")
gpu_model.describe(images[:2])
torch.cuda.synchronize(); t0 = time.perf_counter()
gpu = gpu_model.describe(images)
torch.cuda.synchronize(); dt = time.perf_counter() - t0
err = float(np.abs(gpu - cpu).max())
print(f"effnet-gem on {torch.cuda.get_device_name(0)}: {1e3 * dt / len(images):.2f} ms/image, max |cuda - cpu| = {err:.2e}")
assert err < 1e-3, err
PY
exit $rc
