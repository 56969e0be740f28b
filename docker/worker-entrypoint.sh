#!/bin/sh
# The worker container's entry point. Serves $WORKER_CHECKPOINT if it is set; otherwise the
# default MuJoCo Lift policy under the volume, recorded and trained on first start exactly as
# `blendagger up` does (server.cli.commands.ensure_default_checkpoint: scripted demos, then a
# cpu-small training run; a few minutes on a CPU), and cached for later starts.
# The API key comes from the file $WORKER_API_KEY_FILE (a compose secret); without one the
# worker refuses to start on a non-loopback address, as it does outside a container.
set -eu
VAR_DIR="${WORKER_VAR_DIR:-/var/blendagger}"
TASK="${WORKER_TASK:-lift}"
DEMOS="${WORKER_DEMOS:-20}"
TRAIN_STEPS="${WORKER_TRAIN_STEPS:-}"   # empty: the cpu-small preset's
PORT="${WORKER_PORT:-8001}"
DEVICE="${WORKER_DEVICE:-cpu}"
checkpoint="${WORKER_CHECKPOINT:-}"
if [ -z "$checkpoint" ]; then
  python3 -c '
import sys
from pathlib import Path
from server.cli.commands import ensure_default_checkpoint
steps = int(sys.argv[5]) if sys.argv[5] else None
checkpoint = ensure_default_checkpoint(Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), steps)
Path(sys.argv[4]).write_text(str(checkpoint), encoding="utf-8")
' "$VAR_DIR" "$TASK" "$DEMOS" "$VAR_DIR/.default-checkpoint" "$TRAIN_STEPS"
  checkpoint="$(cat "$VAR_DIR/.default-checkpoint")"
fi
set -- blendagger worker --checkpoint "$checkpoint" --host 0.0.0.0 --port "$PORT" \
  --device "$DEVICE" --checkpoint-roots "$VAR_DIR" "$@"
if [ -n "${WORKER_API_KEY_FILE:-}" ]; then
  set -- "$@" --api-key-file "$WORKER_API_KEY_FILE"
fi
exec "$@"
