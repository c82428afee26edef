# shellcheck shell=bash
# Sourced, not run:  source scripts/_venv.sh requirements/<robot|sim|train|dev>.txt
#
# Creates or refreshes the repository's .venv (Python 3.11: the ROS 2 Jazzy wheels are cp311)
# from one requirements file, then installs this package into it with `pip install -e`.
# Idempotent: the sha256 of the requirements file together with every file it includes (-r/-c)
# and setup.py/setup.cfg is stored in .venv; when it is unchanged pip is not run at all.
# Installing a file also marks the files it includes as installed (dev.txt covers sim.txt).
# Requirements are only ever added: to drop a package, `rm -rf .venv` and run again.
#
# Afterwards the caller's shell has the venv on PATH and a ROS environment:
#   AMENT_PREFIX_PATH  includes the venv prefix (where the message packages' ament index is)
#   ROS_LOG_DIR        default <repo>/log/ros (writable; rclpy.init fails without a log dir)
#   ROS_AUTOMATIC_DISCOVERY_RANGE  default LOCALHOST (no DDS traffic leaves the machine)
#   ROS_DOMAIN_ID      kept if set, else one in 1..100 derived from this shell's pid
# Note: `pip install -e` installs no data_files (no share/mrnav_ros); mrnav_ros.resources
# finds config/ and models/ in the source checkout instead.
#
# Environment knobs: MRNAV_PYTHON (interpreter, default python3.11), MRNAV_VENV (venv dir,
# default <repo>/.venv).

_mrnav_log() { printf '[mrnav venv] %s\n' "$*" >&2; }

_mrnav_venv_main() {
    local req="${1:-}"
    if [[ -z "$req" ]]; then
        _mrnav_log "usage: source scripts/_venv.sh requirements/<name>.txt"
        return 2
    fi
    local repo
    repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    [[ "$req" = /* ]] || req="$repo/$req"
    if [[ ! -f "$req" ]]; then
        _mrnav_log "no such requirements file: $req"
        return 2
    fi
    local venv="${MRNAV_VENV:-$repo/.venv}"
    local python="${MRNAV_PYTHON:-}"
    if [[ -z "$python" ]]; then
        if command -v python3.11 >/dev/null 2>&1; then python=python3.11; else python=python3; fi
    fi
    local pyver
    if ! pyver="$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"; then
        _mrnav_log "cannot run $python (set MRNAV_PYTHON to a Python 3.11 interpreter)"
        return 1
    fi
    if [[ "$pyver" != "3.11" ]]; then
        _mrnav_log "$python is Python $pyver; the ROS 2 Jazzy wheels need 3.11 (set MRNAV_PYTHON)"
        return 1
    fi

    # One line per file in the include closure of $req: "<closure sha256> <path>", $req first.
    local stamps
    stamps="$("$python" - "$req" "$repo/setup.py" "$repo/setup.cfg" <<'PY'
import hashlib
import sys
from pathlib import Path

req, extras = Path(sys.argv[1]).resolve(), [Path(p) for p in sys.argv[2:]]


def includes(path):
    """Files named by -r/-c/--requirement/--constraint lines, relative to ``path``."""
    out = []
    for line in path.read_text().splitlines():
        words = line.split("#", 1)[0].split()
        for i, word in enumerate(words[:-1]):
            if word in ("-r", "-c", "--requirement", "--constraint"):
                out.append((path.parent / words[i + 1]).resolve())
        for word in words:
            for flag in ("--requirement=", "--constraint="):
                if word.startswith(flag):
                    out.append((path.parent / word[len(flag):]).resolve())
    return out


def closure(path, seen=None):
    """``path`` and every file it includes, depth first, each once."""
    seen = [] if seen is None else seen
    if path not in seen:
        seen.append(path)
        for inc in includes(path):
            if not inc.is_file():
                sys.exit(f"{path}: included file {inc} does not exist")
            closure(inc, seen)
    return seen


def digest(path):
    h = hashlib.sha256(f"python {sys.version_info[:2]}\n".encode())
    for f in closure(path) + [e for e in extras if e.is_file()]:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


for f in closure(req):
    print(digest(f), f)
PY
)" || return 1
    local want="${stamps%% *}"
    want="${want%%$'\n'*}"
    local name
    name="$(basename "$req")"
    local stampdir="$venv/.mrnav-stamps"

    if [[ -x "$venv/bin/python" ]] && [[ -f "$stampdir/$name.sha256" ]] \
        && [[ "$(cat "$stampdir/$name.sha256")" == "$want" ]] \
        && "$venv/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
            2>/dev/null; then
        _mrnav_log "$venv is up to date for requirements/$name (nothing to install)"
    else
        local lock="${TMPDIR:-/tmp}/mrnav-venv-$(printf '%s' "$venv" | sha256sum | cut -c1-16).lock"
        # pip's complaint about this machine's file:// extra indexes that lack a package.
        local noise="is ignored: it is neither a file nor a directory"
        # Each step checks its own status: `set -e` does not apply inside `( ... ) || ...`.
        (
            if command -v flock >/dev/null 2>&1; then
                exec 9>"$lock" || exit 1
                flock 9 || exit 1
            fi
            if ! "$venv/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
                2>/dev/null; then
                _mrnav_log "creating $venv with $python ($pyver)"
                "$python" -m venv --clear "$venv" || exit 1
            fi
            _mrnav_log "installing requirements/$name into $venv (a few minutes the first time)"
            rm -f "$stampdir/$name.sha256"
            "$venv/bin/python" -m pip install -q --progress-bar off -r "$req" 2>&1 \
                | { grep -v "$noise" || true; }
            [[ "${PIPESTATUS[0]}" -eq 0 ]] || exit 1
            _mrnav_log "installing mrnav_ros itself (editable, no deps)"
            "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation -e "$repo" 2>&1 \
                | { grep -v "$noise" || true; }
            [[ "${PIPESTATUS[0]}" -eq 0 ]] || exit 1
            mkdir -p "$stampdir" || exit 1
            while IFS= read -r line; do
                printf '%s\n' "${line%% *}" >"$stampdir/$(basename "${line#* }").sha256" || exit 1
            done <<<"$stamps"
        ) || { _mrnav_log "installing into $venv failed"; return 1; }
        _mrnav_log "$venv is ready for requirements/$name"
    fi

    export VIRTUAL_ENV="$venv"
    # The venv's bin first, even when it is already on PATH behind another python (pyenv).
    case ":$PATH:" in
        ":$venv/bin:"*) ;;
        *) local rest=":$PATH:"
           rest="${rest//:$venv\/bin:/:}"
           rest="${rest#:}"
           export PATH="$venv/bin:${rest%:}" ;;
    esac
    case ":${AMENT_PREFIX_PATH:-}:" in
        *":$venv:"*) ;;
        *) export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
    esac
    export ROS_LOG_DIR="${ROS_LOG_DIR:-$repo/log/ros}"
    mkdir -p "$ROS_LOG_DIR"
    export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
    export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(($$ % 100 + 1))}"
    export MRNAV_REPO="$repo"
}

_mrnav_venv_main "$@"
_mrnav_venv_rc=$?
unset -f _mrnav_venv_main
if [[ $_mrnav_venv_rc -ne 0 ]]; then
    unset _mrnav_venv_rc
    return 1 2>/dev/null || exit 1
fi
unset _mrnav_venv_rc
