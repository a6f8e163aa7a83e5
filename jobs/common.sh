# shellcheck shell=bash
# Shared by the job scripts: environment, cache warm-up, restart detection.
# Sourced, not run.  Needs SCENE and OUTPUT; honours HGD_DRY_RUN=1 (print the
# commands instead of running them).

hgd_repo() { (cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd); }

hgd_setup() {
    local user_cache="${NUMBA_CACHE_DIR:-}"
    # One rank per core: no rank may start threads of its own.
    export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1
    if [ "${HGD_DRY_RUN:-0}" = 1 ]; then
        echo "+ source $(hgd_repo)/scripts/env.sh"
    else
        # shellcheck source=/dev/null
        source "$(hgd_repo)/scripts/env.sh" || { echo "hgd job: set-up failed" >&2; exit 1; }
    fi
    # A Numba cache per output folder, warmed by one process before the
    # parallel run so that the ranks load it instead of racing to write it.
    export NUMBA_CACHE_DIR="${user_cache:-$OUTPUT/.numba_cache}"
    hgd_do mkdir -p "$OUTPUT"
    hgd_do hgd-mpi warmup
}

# Print (dry run) or run a command.
hgd_do() {
    if [ "${HGD_DRY_RUN:-0}" = 1 ]; then echo "+ $*"; else "$@"; fi
}

# "--restart DIR" when an earlier job of this run left checkpoints.
hgd_restart_args() {
    if compgen -G "$OUTPUT/checkpoints/checkpoint_*.h5" >/dev/null; then
        echo "--restart $OUTPUT/checkpoints"
    fi
}

# Exit status 3 of hgd-mpi: stopped by a signal (wall-time warning) after
# writing a checkpoint.  Resubmit at most HGD_MAX_RESUBMITS times.
HGD_STOPPED_WITH_CHECKPOINT=3
hgd_should_resubmit() {
    local status=$1
    [ "$status" = "$HGD_STOPPED_WITH_CHECKPOINT" ] && [ "${HGD_RESUBMITS:-0}" -lt "${HGD_MAX_RESUBMITS:-20}" ]
}
