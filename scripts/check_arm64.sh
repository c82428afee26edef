#!/usr/bin/env bash
# Check the robot's ROS-free decision path (dense scan -> observation -> ONNX action) on arm64,
# the Jetson's CPU architecture, under qemu user emulation.
#
#   bash scripts/check_arm64.sh
#
# Builds once (cached) an arm64 Debian bookworm root with Python 3.11 and a venv holding the
# non-ROS pins of requirements/robot.txt (numpy, PyYAML, onnxruntime), copies mrnav_ros/,
# config/, models/, the two arm64 scripts and test/data/arm64_inputs.npz into it and runs
#   scripts/arm64_decision_path.py check test/data/arm64_inputs.npz
# there, i.e. recomputes the actions recorded on x86 and fails if they differ by more than 1e-5.
# A second run reuses the root (only the sources are copied again).
#
# Environment:
#   MRNAV_ARM64_ROOT    where the root lives (default ~/.cache/mrnav_ros/arm64-bookworm)
#   MRNAV_ARM64_MIRROR  Debian mirror for debootstrap (default http://deb.debian.org/debian)
#   MRNAV_ARM64_PYTHON  host Python whose pip downloads the aarch64 wheels (default: the
#                       project venv's python, else python3). The wheels are fetched on the host
#                       with that pip and its configuration (index-url, extra-index-url,
#                       find-links, cert: the same index the host uses) and installed in the root
#                       with --no-index, so the root itself needs no network or CA setup.
# Needs root (or sudo) for debootstrap and chroot, and binfmt_misc for qemu-aarch64 (registered
# here if missing).
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
ROOT="${MRNAV_ARM64_ROOT:-$HOME/.cache/mrnav_ros/arm64-bookworm}"
MIRROR="${MRNAV_ARM64_MIRROR:-http://deb.debian.org/debian}"
INPUTS="test/data/arm64_inputs.npz"
APP=/opt/mrnav_ros    # sources inside the root
VENV=/opt/venv        # venv inside the root
WHEELS=/opt/wheelhouse

if [[ $(id -u) -eq 0 ]]; then SUDO=(); else SUDO=(sudo); fi
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }
log() { printf '[check_arm64] %s\n' "$*"; }

[[ -f "$REPO/$INPUTS" ]] || {
    log "missing $INPUTS; record it on x86 first:"
    log "  python scripts/arm64_decision_path.py record $INPUTS"
    exit 2
}

# Exact pins of the non-ROS runtime packages, taken from requirements/robot.txt.
mapfile -t PINS < <(grep -E '^(numpy|PyYAML|onnxruntime)==' "$REPO/requirements/robot.txt")
[[ ${#PINS[@]} -eq 3 ]] || { log "could not read the numpy/PyYAML/onnxruntime pins"; exit 2; }
PINS_ID="$(printf '%s\n' "${PINS[@]}" | sha256sum | cut -c1-16)"

HOST_PY="${MRNAV_ARM64_PYTHON:-}"
if [[ -z "$HOST_PY" ]]; then
    if [[ -x "$REPO/.venv/bin/python" ]]; then HOST_PY="$REPO/.venv/bin/python"; else HOST_PY=python3; fi
fi

t_start=$(now)

# --- host tools: qemu-user-static, debootstrap, binfmt_misc ------------------------------------
need=()
command -v debootstrap >/dev/null || need+=(debootstrap)
[[ -x /usr/bin/qemu-aarch64-static ]] || need+=(qemu-user-static)
command -v update-binfmts >/dev/null || need+=(binfmt-support)
if ((${#need[@]})); then
    log "installing ${need[*]} with apt"
    "${SUDO[@]}" apt-get update -q
    DEBIAN_FRONTEND=noninteractive "${SUDO[@]}" apt-get install -y -q "${need[@]}"
fi
if [[ ! -e /proc/sys/fs/binfmt_misc/register ]]; then
    "${SUDO[@]}" mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
fi
if [[ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ]]; then
    log "registering qemu-aarch64 with binfmt_misc"
    "${SUDO[@]}" update-binfmts --enable qemu-aarch64 || "${SUDO[@]}" update-binfmts --import qemu-aarch64
fi
grep -q '^enabled' /proc/sys/fs/binfmt_misc/qemu-aarch64 || {
    log "qemu-aarch64 binfmt handler is not enabled"; exit 3; }

# --- chroot helpers (proc and dev mounted only while a command runs) ----------------------------
MOUNTED=()
umount_all() {
    local i
    for ((i = ${#MOUNTED[@]} - 1; i >= 0; i--)); do
        "${SUDO[@]}" umount "${MOUNTED[i]}" 2>/dev/null || "${SUDO[@]}" umount -l "${MOUNTED[i]}" || true
    done
    MOUNTED=()
}
trap umount_all EXIT
# /sys is deliberately NOT mounted: with both the host's /proc and /sys visible, onnxruntime's
# cpuinfo reads the x86 host's CPU description under qemu-user 7.2 and `import onnxruntime`
# dies with SIGSEGV ("qemu: uncaught target signal 11"). Without /sys it only warns
# "cpuinfo_initialize failed" and runs (a qemu artefact; a real arm64 board has its own /sys).
mount_all() {
    local r="$1"
    "${SUDO[@]}" mount -t proc proc "$r/proc" && MOUNTED+=("$r/proc")
    "${SUDO[@]}" mount --bind /dev "$r/dev" && MOUNTED+=("$r/dev")
}
in_root() {  # in_root ROOT CMD...: run CMD inside the arm64 root with a clean environment
    local r="$1"; shift
    mount_all "$r"
    local rc=0
    "${SUDO[@]}" chroot "$r" /usr/bin/env -i HOME=/root LANG=C.UTF-8 \
        PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
        PIP_DISABLE_PIP_VERSION_CHECK=1 "$@" || rc=$?
    umount_all
    return $rc
}

# --- stage 1: Debian bookworm arm64 base with Python 3.11 (cached) -------------------------------
built=0
if [[ ! -f "$ROOT/.mrnav_base_ok" ]]; then
    built=1
    tmp="$ROOT.partial"
    if grep -qE " ($ROOT|$tmp)/" /proc/mounts; then  # never rm -rf a root with /dev mounted in it
        log "something is still mounted under $ROOT or $tmp; unmount it first"; exit 3
    fi
    "${SUDO[@]}" rm -rf "$tmp"
    "${SUDO[@]}" mkdir -p "$(dirname "$ROOT")"
    log "debootstrap bookworm arm64 into $tmp (mirror $MIRROR)"
    t0=$(now)
    "${SUDO[@]}" debootstrap --arch=arm64 --variant=minbase \
        --include=python3,python3-venv,python3-pip,ca-certificates \
        bookworm "$tmp" "$MIRROR"
    log "debootstrap took $(secs "$t0" "$(now)") s"
    "${SUDO[@]}" rm -rf "$ROOT"
    "${SUDO[@]}" mv "$tmp" "$ROOT"
    "${SUDO[@]}" touch "$ROOT/.mrnav_base_ok"
fi

# --- stage 2: venv with the exact robot pins (cached per pin set) -------------------------------
if [[ "$("${SUDO[@]}" cat "$ROOT/.mrnav_venv_ok" 2>/dev/null || true)" != "$PINS_ID" ]]; then
    built=1
    t0=$(now)
    log "pins from requirements/robot.txt: ${PINS[*]}"
    log "host pip index configuration ($HOST_PY -m pip config list):"
    "$HOST_PY" -m pip config list 2>/dev/null | grep -Ei 'index|find-links|cert' | sed 's/^/    /' || true
    env | grep -E '^PIP_(INDEX_URL|EXTRA_INDEX_URL|FIND_LINKS|CERT)=' | sed 's/^/    /' || true
    dl="$(mktemp -d)"
    "$HOST_PY" -m pip download --quiet --only-binary=:all: --platform manylinux_2_28_aarch64 \
        --platform manylinux_2_17_aarch64 --platform manylinux2014_aarch64 \
        --platform linux_aarch64 --python-version 3.11 --implementation cp --abi cp311 \
        --abi abi3 --abi none -d "$dl" "${PINS[@]}"
    "${SUDO[@]}" rm -rf "$ROOT$WHEELS" "$ROOT$VENV"
    "${SUDO[@]}" mkdir -p "$ROOT$WHEELS"
    "${SUDO[@]}" cp "$dl"/*.whl "$ROOT$WHEELS/"
    rm -rf "$dl"
    log "wheels: $(ls "$ROOT$WHEELS" | tr '\n' ' ')"
    in_root "$ROOT" /usr/bin/python3 -m venv "$VENV"
    in_root "$ROOT" "$VENV/bin/python" -m pip install --quiet --no-index \
        --find-links "$WHEELS" "${PINS[@]}"
    printf '%s\n' "$PINS_ID" | "${SUDO[@]}" tee "$ROOT/.mrnav_venv_ok" >/dev/null
    log "venv took $(secs "$t0" "$(now)") s"
fi
t_built=$(now)
if ((built)); then
    log "build: $(secs "$t_start" "$t_built") s (root $ROOT)"
else
    log "build: cached root reused, $(secs "$t_start" "$t_built") s (root $ROOT)"
fi

# --- copy the sources (fresh every run) --------------------------------------------------------
"${SUDO[@]}" rm -rf "$ROOT$APP"
"${SUDO[@]}" mkdir -p "$ROOT$APP/scripts" "$ROOT$APP/test/data"
(cd "$REPO" && tar --exclude=__pycache__ --exclude='*.pyc' -cf - mrnav_ros config models) \
    | "${SUDO[@]}" tar -xf - -C "$ROOT$APP"
"${SUDO[@]}" cp "$REPO/scripts/arm64_decision_path.py" "$REPO/scripts/check_arm64.sh" \
    "$ROOT$APP/scripts/"
"${SUDO[@]}" cp "$REPO/$INPUTS" "$ROOT$APP/$INPUTS"

# --- the check, under qemu ---------------------------------------------------------------------
log "running the decision-path check inside the arm64 root (qemu-aarch64)"
t0=$(now)
rc=0
in_root "$ROOT" /usr/bin/sh -c "cd $APP && exec env MRNAV_ROS_SHARE=$APP \
    $VENV/bin/python scripts/arm64_decision_path.py check $INPUTS" || rc=$?
t_end=$(now)
log "check: $(secs "$t0" "$t_end") s (exit $rc); total $(secs "$t_start" "$t_end") s"
exit $rc
