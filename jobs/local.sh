#!/bin/bash
# hgd_mpi on a workstation: N ranks of mpirun, with the same warm-up and
# restart logic as the cluster scripts.
#
#   jobs/local.sh N SCENE [OUTPUT] [more hgd-mpi run options]
#   jobs/local.sh --dry-run N SCENE ...     # print the commands only
#
# If OUTPUT already holds checkpoints (a run stopped by Ctrl-C, a signal or
# --stop-after), the run continues from the newest good one.
set -u
if [ "${1:-}" = "--dry-run" ]; then export HGD_DRY_RUN=1; shift; fi
if [ $# -lt 2 ]; then
    echo "usage: jobs/local.sh [--dry-run] N SCENE [OUTPUT] [hgd-mpi run options]" >&2
    exit 2
fi
RANKS=$1
SCENE=$2
OUTPUT="${3:-output/$(basename "$SCENE" .toml)}"
shift $(( $# >= 3 ? 3 : 2 ))
# shellcheck source=jobs/common.sh
source "$(cd "$(dirname "$0")" && pwd)/common.sh"
hgd_setup
CORES=$(nproc --all)   # (plain nproc obeys OMP_NUM_THREADS=1)
EXTRA=()
[ "$RANKS" -gt "$CORES" ] && EXTRA+=(--oversubscribe)
# shellcheck disable=SC2046
hgd_do mpirun -n "$RANKS" "${EXTRA[@]}" hgd-mpi run "$SCENE" --output "$OUTPUT" $(hgd_restart_args) "$@"
