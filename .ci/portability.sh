#!/usr/bin/env bash
# The README's test command on CPUs other than the one at hand, each from a fresh clone of HEAD
# with a fresh virtualenv.  A maintainers' tool: .ci/run does not call it (the aarch64 suite took
# about an hour under emulation here).  The README's "Platforms" table quotes its runs.
#
#   .ci/portability.sh x86-64-v2   on an x86-64 machine: numpy, numba and PIQP held to
#                                  x86-64-v2 (no AVX2, no FMA): NPY_DISABLE_CPU_FEATURES=X86_V3,
#                                  NUMBA_CPU_NAME=generic, PIQP's plain build (a sitecustomize
#                                  in the venv hides the CPU's AVX2/AVX-512 from PIQP's loader).
#                                  OpenBLAS keeps its own choice of kernels.
#   .ci/portability.sh aarch64     Debian 12 arm64 in a chroot under qemu-user, emulating a
#                                  Cortex-A72 (a Raspberry Pi 4's CPU: numpy's NEON baseline,
#                                  OpenBLAS's Cortex-A57 kernels, LLVM's cortex-a72 for numba),
#                                  with PyPI's aarch64 wheels.  Needs root and Debian's
#                                  debootstrap, qemu-user-static and binfmt-support; the chroot
#                                  goes to $ARM_ROOT (default /srv/arm64-bookworm), made once.
#                                  Runs `companion warm-up` before the tests (emulated, the
#                                  kernels' compile takes minutes).
#
# PYTEST_ARGS (default empty: the whole suite) is passed to pytest, e.g. a subset of the tests.
# Output: the suite's summary line and its 40 slowest tests; exit status pytest's.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
target="${1:-}"
work="$(mktemp -d /tmp/portability-XXXXXX)"

case "$target" in
x86-64-v2)
    git clone -q "$repo" "$work/repo"
    python3 -m venv "$work/venv"
    # shellcheck disable=SC1091
    . "$work/venv/bin/activate"
    purelib="$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    cat > "$purelib/sitecustomize.py" <<'PY'
# .ci/portability.sh x86-64-v2: PIQP loads its plain build (piqp/__init__.py picks the AVX-512
# or AVX2 build from piqp.instruction_set; this stands in for that module).
import sys
import types

_m = types.ModuleType("piqp.instruction_set")
_m.avx2 = False
_m.avx512f = False
sys.modules["piqp.instruction_set"] = _m
PY
    export NPY_DISABLE_CPU_FEATURES=X86_V3 NUMBA_CPU_NAME=generic
    export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 PYTHONUNBUFFERED=1
    cd "$work/repo"
    python3 -m pip install -q -e '.[test]'
    python3 -c 'import numpy; numpy.show_runtime()' 2>&1 | sed -n 1,12p
    python3 -c 'import piqp, sys; print("PIQP build:", [m for m in sys.modules if m.startswith("piqp.piqp_python")])'
    # shellcheck disable=SC2086
    python3 -m pytest -p no:cacheprovider -q -rfE --durations=40 ${PYTEST_ARGS:-}
    ;;
aarch64)
    root="${ARM_ROOT:-/srv/arm64-bookworm}"
    if [ ! -x "$root/usr/bin/python3" ]; then
        debootstrap --arch=arm64 --variant=minbase \
            --include=python3,python3-venv,python3-pip,ca-certificates,git,procps \
            bookworm "$root" http://deb.debian.org/debian
    fi
    update-binfmts --enable qemu-aarch64 >/dev/null 2>&1 || true
    cp /etc/resolv.conf "$root/etc/resolv.conf"
    # the host's bundle: a proxy's CA, where there is one, is in it
    cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
    for m in proc sys dev dev/shm dev/pts; do
        mountpoint -q "$root/$m" || mount --bind "/$m" "$root/$m"
    done
    rm -rf "$root/work/repo"
    mkdir -p "$root/work"
    git clone -q "$repo" "$root/work/repo"
    chroot "$root" /usr/bin/env -i PATH=/usr/bin:/bin HOME=/root QEMU_CPU=cortex-a72 \
        PIP_CERT=/etc/ssl/certs/ca-certificates.crt \
        OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 PYTHONUNBUFFERED=1 PYTEST_ARGS="${PYTEST_ARGS:-}" \
        /bin/bash -euc '
        cd /work/repo
        rm -rf /opt/portability-venv
        python3 -m venv /opt/portability-venv
        . /opt/portability-venv/bin/activate
        python3 -c "import platform, sys; print(platform.machine(), sys.version.split()[0])"
        python3 -m pip install -q -e ".[test]"
        python3 -c "import numpy; numpy.show_runtime()" 2>&1 | sed -n 1,12p
        companion warm-up
        python3 -m pytest -p no:cacheprovider -q -rfE --durations=40 $PYTEST_ARGS'
    ;;
*)
    echo "usage: $0 x86-64-v2 | aarch64" >&2
    exit 2
    ;;
esac
