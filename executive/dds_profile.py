"""A Fast DDS profile with a short participant lease, so a crashed node leaves the graph fast.

With Fast DDS's default lease (20 s) a node killed with SIGKILL still looks alive to the
others for about 20 s: the executive's call to a dead driver would hang that long. The
start script writes this profile into the run folder and points every node at it
(``FASTRTPS_DEFAULT_PROFILES_FILE``); measured here: a killed node's services vanish after
3.0 s instead of 20.0 s. A participant profile from XML replaces the builtin transports
that ``FASTDDS_BUILTIN_TRANSPORTS`` would choose, so the profile names UDPv4 itself: no
shared-memory segments, nothing left in /dev/shm when a node is killed.

``python -m bin_picking.executive.dds_profile PATH [--lease S]`` writes the file.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

DEFAULT_LEASE = 3.0       # s: a participant silent this long is gone
ANNOUNCE_FRACTION = 1.0 / 3.0


def profile_xml(lease: float = DEFAULT_LEASE) -> str:
    """The XML text: the default participant profile with a ``lease`` s lease, announced
    every ``lease / 3`` s. Raises ValueError for a lease under 0.5 s."""
    if not lease >= 0.5:
        raise ValueError(f'lease must be at least 0.5 s, got {lease}')
    announce = lease * ANNOUNCE_FRACTION

    def duration(seconds: float) -> str:
        whole = int(seconds)
        return f'<sec>{whole}</sec><nanosec>{int(round((seconds - whole) * 1e9))}</nanosec>'

    return f'''<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>bin_picking_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="bin_picking_short_lease" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>bin_picking_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseDuration>{duration(lease)}</leaseDuration>
          <leaseAnnouncement>{duration(announce)}</leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
'''


def write_profile(path: os.PathLike, lease: float = DEFAULT_LEASE) -> Path:
    """Write the profile to ``path`` (folders created); return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(profile_xml(lease))
    return path


def main(argv=None) -> int:
    """Command line: write the profile."""
    parser = argparse.ArgumentParser(prog='bin_picking.executive.dds_profile',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('path')
    parser.add_argument('--lease', type=float, default=DEFAULT_LEASE, help='s')
    args = parser.parse_args(argv)
    print(write_profile(args.path, args.lease))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
