# Source this file to use the bin_picking venv in a shell: `source tools/env.sh`.
# Puts the venv first on PATH and tells ROS tools where the packages are installed.
_bin_picking_repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_bin_picking_venv="${BIN_PICKING_VENV:-$_bin_picking_repo/.venv}"
export VIRTUAL_ENV="$_bin_picking_venv"
export PATH="$_bin_picking_venv/bin:$PATH"
export AMENT_PREFIX_PATH="$_bin_picking_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _bin_picking_repo _bin_picking_venv
