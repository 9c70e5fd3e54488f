#!/usr/bin/env bash
# Builds .venv-readers: an interpreter with the independent readers our exports are checked
# against (tests/test_formats_readers.py runs them in a subprocess of it): datumaro, the
# dataset framework CVAT uses, and TrackEval, the MOTChallenge / HOTA reference evaluator.
# They cannot join .venv: datumaro pins opencv-python-headless 4.x (the project needs 5.1)
# and TrackEval depends on opencv-python, a second `cv2` next to the headless one.
# TrackEval is installed without its dependencies for that reason (it imports cv2 only
# for datasets we do not use), with the two it needs to score MOT: scipy and tabulate.
# Usage: benchmarks/setup_readers_env.sh [PYTHON]   (from the repository root; idempotent)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-python3}"
DATUMARO_VERSION="1.13.12"
TRACKEVAL_VERSION="1.3.0"
if [ ! -x .venv-readers/bin/python ]; then
  "$PY" -m venv .venv-readers
fi
.venv-readers/bin/python -m pip install -q "datumaro==${DATUMARO_VERSION}"
.venv-readers/bin/python -m pip install -q --no-deps "trackeval==${TRACKEVAL_VERSION}"
.venv-readers/bin/python -m pip install -q "scipy==1.17.1" "tabulate==0.10.0"
.venv-readers/bin/python - <<'PY'
import datumaro, trackeval
print(f"datumaro {datumaro.__version__}, trackeval {trackeval.__version__ if hasattr(trackeval, '__version__') else 'installed'}")
PY
echo "readers interpreter: $(pwd)/.venv-readers/bin/python"
