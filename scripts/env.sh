#!/usr/bin/env bash
# Set up everything hgd_mpi needs on a Debian machine and export the
# environment to run it.  Sourced by ./dev.sh; safe to run again: each step
# checks first and does nothing when its result is already present.
#
#   * Debian packages: Open MPI and HDF5 built against it (parallel HDF5).
#   * A virtual environment, cached outside the clone (keyed on the
#     requirements file, so a change of pins builds a fresh one), holding
#     numpy, numba, mpi4py and h5py compiled against the parallel HDF5.
#   * This checkout installed into it in editable mode.
set -euo pipefail

HGD_REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HGD_HDF5_DIR=/usr/lib/x86_64-linux-gnu/hdf5/openmpi
REQS="$HGD_REPO/scripts/requirements.txt"
req_hash="$(sha256sum "$REQS" | cut -c1-12)"
py_tag="$(python3 -c 'import sys; print(f"py{sys.version_info[0]}{sys.version_info[1]}")')"
HGD_VENV="${HGD_MPI_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/hgd_mpi/venv-$py_tag-$req_hash}"

say() { printf '[hgd-mpi setup] %s\n' "$*" >&2; }

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

install_debian_packages() {
    # (shellcheck: the test suite checks the job scripts with it.)
    local pkgs=(libopenmpi-dev openmpi-bin libhdf5-openmpi-dev pkg-config shellcheck)
    local missing=()
    for p in "${pkgs[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
    done
    [ ${#missing[@]} -eq 0 ] && return 0
    say "installing Debian packages: ${missing[*]}"
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
}

build_venv() {
    [ -f "$HGD_VENV/.complete" ] && return 0
    say "building the Python environment in $HGD_VENV (about 4 minutes, once)"
    rm -rf "$HGD_VENV"
    mkdir -p "$(dirname "$HGD_VENV")"
    python3 -m venv "$HGD_VENV"
    local pip=("$HGD_VENV/bin/python" -m pip --disable-pip-version-check -q)
    "${pip[@]}" install --upgrade pip
    # Build tools first, then everything with a wheel, then h5py from source
    # against Debian's parallel HDF5.  --no-build-isolation matters: with
    # isolation pip compiles mpi4py from source for h5py's build (>20 GB RAM).
    "${pip[@]}" install -r "$REQS"
    CC=mpicc HDF5_MPI=ON HDF5_DIR="$HGD_HDF5_DIR" \
        "${pip[@]}" install --no-binary=h5py --no-build-isolation \
        "$(grep -E '^#h5py==' "$REQS" | cut -c2-)"
    "$HGD_VENV/bin/python" - <<'PY'
import sys, h5py
if not h5py.get_config().mpi:
    sys.exit("h5py was built without MPI support; remove the environment and rerun")
PY
    touch "$HGD_VENV/.complete"
}

install_package() {
    # Editable install of this clone; redone only when the environment points
    # at another checkout (the environment is shared between clones).
    local where
    # (Asked from / so that the checkout itself is not on sys.path.)
    where="$(cd / && "$HGD_VENV/bin/python" -c 'import hgd_mpi, os; print(os.path.dirname(os.path.dirname(hgd_mpi.__file__)))' 2>/dev/null || true)"
    if [ "$where" != "$HGD_REPO" ] || [ ! -x "$HGD_VENV/bin/hgd-mpi" ]; then
        say "installing hgd_mpi from $HGD_REPO"
        "$HGD_VENV/bin/python" -m pip --disable-pip-version-check -q install \
            --no-deps --no-build-isolation -e "$HGD_REPO"
    fi
}

install_debian_packages
build_venv
install_package

export PATH="$HGD_VENV/bin:$PATH"
# Open MPI refuses root unless told; these machines run everything as root.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
# One thread per rank: ranks, not threads, share the cores.
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1
# Numba's cache is per clone so concurrent CI runs do not race.
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$HGD_REPO/.numba_cache}"
set +euo pipefail
