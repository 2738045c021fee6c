# Source this file to use the bin_picking venv in a shell: `source tools/env.sh`.
# Puts the venv first on PATH and tells ROS tools where the packages are installed.
_bin_picking_repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_bin_picking_venv="${BIN_PICKING_VENV:-$_bin_picking_repo/.venv}"
export VIRTUAL_ENV="$_bin_picking_venv"
export PATH="$_bin_picking_venv/bin:$PATH"
export AMENT_PREFIX_PATH="$_bin_picking_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# the start script's Fast DDS profile (UDP on 127.0.0.1 only, nothing in /dev/shm, 3 s lease;
# written by tools/bootstrap.sh), unless a profile of your own is set
if [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ] \
    && [ -f "$_bin_picking_venv/share/bin_picking/fastdds_profile.xml" ]; then
  export FASTRTPS_DEFAULT_PROFILES_FILE="$_bin_picking_venv/share/bin_picking/fastdds_profile.xml"
  export FASTDDS_DEFAULT_PROFILES_FILE="$FASTRTPS_DEFAULT_PROFILES_FILE"
  export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET   # LOCALHOST would add shared memory
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _bin_picking_repo _bin_picking_venv
