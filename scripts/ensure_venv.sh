# Sourced by the other scripts: make sure .venv exists with the pinned requirements.
# The stamp file records which requirements.txt the environment was built from.
PYTHON=${SPACEWARP_PYTHON:-python3.11}
stamp=.venv/.requirements.sha256
want=$(sha256sum requirements.txt | cut -d' ' -f1)
if [[ ! -x .venv/bin/python || ! -f $stamp || $(cat "$stamp") != "$want" ]]; then
  if ! command -v "$PYTHON" >/dev/null 2>&1; then
    echo "Spacewarp needs Python 3.11 (bpy 5.0.1 is built for it): $PYTHON not found" >&2
    exit 2
  fi
  echo "Setting up .venv with $("$PYTHON" --version) and requirements.txt ..." >&2
  "$PYTHON" -m venv .venv
  .venv/bin/python -m pip install --quiet -r requirements.txt >&2
  echo "$want" > "$stamp"
fi
