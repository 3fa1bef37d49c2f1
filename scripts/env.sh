# Source me (bash): puts gra_ros's venv and colcon workspace in this shell.
#   source scripts/env.sh
# - activates .venv and puts it on AMENT_PREFIX_PATH (the ROS wheels keep their ament index under .venv/share)
# - sources install/setup.bash (with `set -u` lifted while it runs: colcon's scripts break under it)
# - keeps DDS on this machine: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID when unset
#   (set your own to talk to other machines: export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET before sourcing).
# Run scripts/setup first; it creates everything this file expects.

_gra_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
case $- in *u*) _gra_had_u=1; set +u ;; *) _gra_had_u=0 ;; esac

if [ ! -f "$_gra_root/.venv/bin/activate" ] || [ ! -f "$_gra_root/install/setup.bash" ]; then
  echo "gra_ros: no environment yet; run $_gra_root/scripts/setup first" >&2
else
  # shellcheck disable=SC1091
  VIRTUAL_ENV_DISABLE_PROMPT=1 source "$_gra_root/.venv/bin/activate"
  if [ "${ROS_DISTRO:-}" != "jazzy" ]; then
    case ":${AMENT_PREFIX_PATH:-}:" in
      *":$_gra_root/.venv:"*) ;;
      *) export AMENT_PREFIX_PATH="$_gra_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
    esac
  fi
  # shellcheck disable=SC1091
  source "$_gra_root/install/setup.bash"
  export GRA_ROS_ROOT="$_gra_root"
  export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$_gra_root/.cache/numba}"
fi

export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
# Domain ids 0..101 are safe with Fast DDS on Linux; derive one from this shell's pid so that
# two shells (or two CI jobs) on one machine do not hear each other by accident.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 90) + 10 ))}"

[ "$_gra_had_u" = 1 ] && set -u
unset _gra_root _gra_had_u
