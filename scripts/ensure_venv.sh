# Sourced by the other scripts: make sure a virtual environment exists with its
# pinned requirements. VENV (default .venv) and REQUIREMENTS (default
# requirements.txt) choose which; the stamp file records which requirements
# file the environment was built from.
PYTHON=${SPACEWARP_PYTHON:-python3.11}
VENV=${VENV:-.venv}
REQUIREMENTS=${REQUIREMENTS:-requirements.txt}
stamp=$VENV/.requirements.sha256
want=$(sha256sum "$REQUIREMENTS" | cut -d' ' -f1)
if [[ ! -x $VENV/bin/python || ! -f $stamp || $(cat "$stamp") != "$want" ]]; then
  if ! command -v "$PYTHON" >/dev/null 2>&1; then
    echo "Spacewarp needs Python 3.11 (the bpy wheels are built for it): $PYTHON not found" >&2
    exit 2
  fi
  echo "Setting up $VENV with $("$PYTHON" --version) and $REQUIREMENTS ..." >&2
  "$PYTHON" -m venv "$VENV"
  "$VENV"/bin/python -m pip install --quiet -r "$REQUIREMENTS" >&2
  echo "$want" > "$stamp"
fi
