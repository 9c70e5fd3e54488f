#!/usr/bin/env bash
# Builds .venv-contrib: a separate interpreter for OpenCV's classic trackers (CSRT, KCF, MOSSE,
# MedianFlow, MIL, Boosting, TLD). They live in opencv-contrib-python-headless, which installs
# the same `cv2` module as the project's opencv-python-headless, so the two cannot share one
# environment; `bench` runs these trackers in a worker subprocess of this interpreter instead
# (drotrack_annotate/peers.py, `--contrib-python` or DROTRACK_CONTRIB_PYTHON).
# Usage: benchmarks/setup_contrib_env.sh [PYTHON]   (from the repository root; idempotent)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-python3}"
# Same OpenCV version as the main environment, so both sides decode frames identically.
OPENCV_VERSION="5.1.0.95"
if [ ! -x .venv-contrib/bin/python ]; then
  "$PY" -m venv .venv-contrib
fi
.venv-contrib/bin/python -m pip install -q "opencv-contrib-python-headless==${OPENCV_VERSION}" "numpy>=2.0,<3"
.venv-contrib/bin/python - <<'PY'
import cv2
names = ["CSRT", "KCF", "MOSSE", "MedianFlow", "MIL", "Boosting", "TLD"]
ok = [n for n in names if hasattr(cv2, f"Tracker{n}_create")
      or hasattr(getattr(cv2, "legacy", None), f"Tracker{n}_create")]
print(f"cv2 {cv2.__version__}: classic trackers available: {', '.join(ok)}")
PY
echo "contrib interpreter: $(pwd)/.venv-contrib/bin/python"
