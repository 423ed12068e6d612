#!/bin/sh
# The project's one install procedure, used by the Makefile (tests, demo) and the Dockerfile.
#   scripts/install.sh VENV EXTRAS [editable]
# EXTRAS is a comma list of pyproject extras ("" for the service alone). torch comes first and
# pinned, when an extra needs it, because a plain "torch" requirement pulls a multi-GB CUDA build.
set -eu
venv=$1
extras=${2:-}
mode=${3:-}
python=${PYTHON:-python3}
"$python" -m venv "$venv"
"$venv/bin/pip" install --quiet --upgrade pip
case ",$extras," in
  *,trainer,*|*,macbf,*) "$venv/bin/pip" install --quiet torch==2.13.0 ;;
esac
spec="."
[ -n "$extras" ] && spec=".[$extras]"
if [ "$mode" = editable ]; then
  "$venv/bin/pip" install --quiet -e "$spec"
else
  "$venv/bin/pip" install --quiet "$spec"
fi
