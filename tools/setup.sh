#!/usr/bin/env bash
# make setup: create the virtual environment and install eNavi into it, ROS interfaces included.
#
# Usage: tools/setup.sh PYTHON VENV EXTRAS
# Every failure ends with one line "make setup: <reason>" and a non-zero exit. Rerunning after an
# interruption continues: a venv that does not run is made again, pip completes what is missing,
# and the completion stamp is written only once everything imports.
set -uo pipefail

python_cmd=${1:-python3.11}
venv=${2:-.venv}
extras=${3:-ros,dev,export}
stamp="$venv/.enavi-setup-complete"
log="$venv/setup.log"

fail() { echo "make setup: $*" >&2; exit 1; }
step() { printf '==> %s\n' "$*"; }

# --- prerequisites ------------------------------------------------------------------------------
if [ -n "${ROS_DISTRO:-}" ]; then
  fail "a ROS ${ROS_DISTRO} install is sourced in this shell (ROS_DISTRO is set) and must not mix with pip's ROS wheels: open a new shell, or follow README 'On the robot'"
fi
# A child that inherits this flag from another ROS-wheels venv cannot load rclpy (ROS_FROM_PIP.md).
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE

command -v "$python_cmd" >/dev/null 2>&1 || fail "'$python_cmd' not found: install Python 3.10-3.13 or run 'make setup PYTHON=/path/to/python3'"
py_version=$("$python_cmd" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null) \
  || fail "'$python_cmd' does not run"
case "$py_version" in
  3.10|3.11|3.12|3.13) ;;
  *) fail "Python $py_version from '$python_cmd' is not supported (the ROS 2 Jazzy wheels exist for 3.10-3.13; this machine's tested one is 3.11)" ;;
esac
"$python_cmd" -c 'import venv, ensurepip' 2>/dev/null || fail "'$python_cmd' lacks the venv/ensurepip modules (Debian: apt install python3-venv)"

command -v cmake >/dev/null 2>&1 || fail "cmake not found; the ROS interface packages are built with CMake >= 3.20 (Debian: apt install cmake)"
cmake_version=$(cmake --version | head -n 1 | grep -oE '[0-9]+\.[0-9]+' | head -n 1)
printf '%s\n3.20\n' "$cmake_version" | sort -V -C -r 2>/dev/null || fail "cmake $cmake_version is too old; need >= 3.20"
command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || fail "no C compiler (cc or gcc) found; the ROS typesupport is compiled C (Debian: apt install build-essential)"
command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || fail "no C++ compiler (c++ or g++) found; the ROS typesupport has C++ parts (Debian: apt install build-essential)"
"$python_cmd" -c 'import sysconfig, os, sys; sys.exit(0 if os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")) else 1)' \
  || fail "the Python headers for $python_cmd are missing (Debian: apt install python${py_version}-dev)"

# --- is everything installed already? ----------------------------------------------------------
inputs_hash=$( { echo "$extras $py_version"; cat pyproject.toml; { find enavi_msgs_py -name '*.msg' -o -name 'CMakeLists.txt' -o -name '*.cmake' -o -name 'package.xml' -o -name '*.in' -o -path '*_pip_build/*.py'; find . -mindepth 2 -maxdepth 2 -name package.xml; } | sort | xargs cat; } | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$inputs_hash" ] && "$venv/bin/python" -c 'import rclpy, enavi_msgs.msg' >/dev/null 2>&1; then
  step "up to date: $venv (delete $stamp to force a reinstall)"
  exit 0
fi

# --- the virtual environment -------------------------------------------------------------------
rm -f "$stamp"
if [ -d "$venv" ]; then
  venv_version=$("$venv/bin/python" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || echo broken)
  if [ "$venv_version" != "$py_version" ]; then
    step "removing $venv (it holds Python '$venv_version', want $py_version)"
    rm -rf "$venv"
  fi
fi
if [ ! -d "$venv" ]; then
  step "creating $venv with Python $py_version"
  "$python_cmd" -m venv "$venv" || { rm -rf "$venv"; fail "could not create the virtual environment $venv"; }
fi
: > "$log"

run_logged() {
  # Run a pip step with its output in the log; on failure show the lines that say why.
  local what=$1; shift
  step "$what (log: $log)"
  local start=$SECONDS
  if ! "$@" >>"$log" 2>&1; then
    grep -v "WARNING: Location" "$log" | grep -iE 'error|failed|not found|no matching' | tail -n 8 >&2
    fail "$what failed; see $log (rerun make setup to continue)"
  fi
  printf '    done in %ss\n' "$((SECONDS - start))"
}

run_logged "upgrading pip" "$venv/bin/python" -m pip install --upgrade 'pip>=24'
# The editable install builds event_camera_msgs and enavi_msgs (scikit-build-core, ~30 s) and
# pulls torch/torchvision (~90 s from this machine's wheel cache).
run_logged "installing eNavi and its dependencies [$extras]" \
  "$venv/bin/python" -m pip install --progress-bar off -e ".[$extras]"

# --- prove it works in a fresh interpreter, nothing sourced ------------------------------------
step "checking the installation"
check_output=$(env -u AMENT_PREFIX_PATH -u LD_LIBRARY_PATH -u PYTHONPATH "$venv/bin/python" - <<'PY' 2>&1
import rclpy
from rclpy.type_support import check_for_type_support
from event_camera_msgs.msg import EventPacket
from enavi_msgs.msg import RecorderStatus, SyncedObservation, TriggerEvent
for msg_type in (EventPacket, RecorderStatus, SyncedObservation, TriggerEvent):
    check_for_type_support(msg_type)
import enavi_msgs_py
enavi_msgs_py.typestore()
import cv2, h5py, hdf5plugin, numba, torch, torchvision
cv2.HOGDescriptor_getDefaultPeopleDetector()
print(f"rclpy ok, interfaces ok, torch {torch.__version__}, torchvision {torchvision.__version__}, OpenCV {cv2.__version__}")
PY
) || { echo "$check_output" | tail -n 5 >&2; fail "the installed environment does not import (see above)"; }
echo "    $check_output"
echo "$inputs_hash" > "$stamp"
step "ready: source $venv/bin/activate (nothing else needs sourcing)"
