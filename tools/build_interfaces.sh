#!/usr/bin/env bash
# Build the ROS interface packages in interfaces/ (tf2_msgs, rosbag2_interfaces, ...) that the PyPI ROS wheels lack,
# and install them into the venv itself, beside the wheels' own message packages:
#   python modules -> $VENV/lib/python3.11/site-packages/<pkg>/ (so `import tf2_msgs.msg` works, no sourcing)
#   libraries      -> $VENV/lib/ (the wheels' bootstrapper puts it on LD_LIBRARY_PATH for every venv python)
#   share, ament index -> $VENV/share/
# Run by tools/setup.sh (`make setup`); safe to run alone. Re-runs are skipped while interfaces/, this script and
# requirements-build.txt are unchanged and every package is installed.
# On a host with /opt/ros/jazzy the system packages are used and nothing is built or overlaid.
# Why the pins and the include-directory fix: interfaces/README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
ROS_JAZZY=/opt/ros/jazzy
SRC=interfaces

log() { printf '[rbot interfaces] %s\n' "$*"; }

mapfile -t pkgs < <(for x in "$SRC"/*/package.xml; do basename "$(dirname "$x")"; done)

if [ -f "$ROS_JAZZY/setup.bash" ]; then
  for p in "${pkgs[@]}"; do
    [ -f "$ROS_JAZZY/share/$p/package.xml" ] && continue
    deb="ros-jazzy-${p//_/-}"
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
      log "installing $deb (system ROS, not built here)"
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$deb" >/dev/null
    else
      log "WARNING: $ROS_JAZZY has no $p; install $deb (it is never built over a system ROS)"
    fi
  done
  exit 0
fi

VENV_ABS=$(cd "$VENV" && pwd)
PY="$VENV_ABS/bin/python"
stamp="$VENV_ABS/.rbot-interfaces.sha"
want=$( (find "$SRC" -type f | LC_ALL=C sort | xargs cat; cat "$0" requirements-build.txt) | sha256sum | cut -d' ' -f1)
installed=1
for p in "${pkgs[@]}"; do [ -f "$VENV_ABS/share/$p/package.xml" ] || installed=0; done
if [ "$installed" = 1 ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ]; then
  exit 0
fi

for tool in cmake cc; do
  command -v "$tool" >/dev/null || { log "ERROR: building interfaces/ needs $tool (apt-get install cmake gcc)"; exit 1; }
done
log "installing the build wheels (requirements-build.txt)"
"$PY" -m pip install -q --disable-pip-version-check -r requirements-build.txt 2>&1 | grep -v '^WARNING: Location' || true

work="$VENV_ABS/.rbot-interfaces"
mkdir -p "$work"
py_inc=$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['include'])")
np_inc=$("$PY" -c "import numpy; print(numpy.get_include())")
log "building ${pkgs[*]} into $VENV"
# --base-paths keeps colcon out of the venv; --merge-install into the venv puts every package where the wheels are.
if ! (
  export AMENT_PREFIX_PATH="$VENV_ABS" CMAKE_PREFIX_PATH="$VENV_ABS" PATH="$VENV_ABS/bin:$PATH"
  "$VENV_ABS/bin/colcon" --log-base "$work/log" build --base-paths "$SRC" --build-base "$work/build" \
    --install-base "$VENV_ABS" --merge-install \
    --cmake-args -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release -DPython3_EXECUTABLE="$PY" \
    -DCMAKE_PROJECT_INCLUDE="$PWD/$SRC/cmake/wheel_include_dirs.cmake" \
    -DRBOT_PYTHON_INCLUDE_DIR="$py_inc" -DRBOT_NUMPY_INCLUDE_DIR="$np_inc"
) >"$work/build.log" 2>&1; then
  log "ERROR: building the interface packages failed; see $work/build.log"
  tail -30 "$work/build.log"
  exit 1
fi
for p in "${pkgs[@]}"; do
  "$PY" -c "import $p" || { log "ERROR: $p was built but does not import"; exit 1; }
done
echo "$want" >"$stamp"
log "ready: ${pkgs[*]}"
