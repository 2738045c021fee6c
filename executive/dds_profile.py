"""The Fast DDS profile of every bin_picking process: UDP on localhost only, a short lease.

Transport: UDPv4 on 127.0.0.1 only, no shared memory. ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``
is not enough, and neither is a profile alone while ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is
``LOCALHOST``: in that mode rmw_fastrtps (Jazzy) adds its own shared-memory and UDP transports
to every participant (measured here: each node mapped ``/dev/shm/fastrtps_*`` segments and
port files, and ``kill -9`` left them behind). So this profile does the localhost-only part
itself (an interface allow-list of 127.0.0.1, unicast discovery locators on 127.0.0.1,
127.0.0.1 as the initial peer, no multicast) and the processes run with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, where the rmw leaves the transports of the profile
alone. A tool started with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (e.g. ``ros2 node
list``) still finds these nodes: it sends its discovery to 127.0.0.1.

Socket buffers of 4 MB (the kernel caps them at net.core.rmem_max / wmem_max): with the
default 208 kB a 4.2 MB cloud sent as 64 kB fragments overflows the receiving socket when
the machine is loaded, and the lost fragments are repaired only at the reliable writer's
heartbeats.

Lease: with Fast DDS's default (20 s) a node killed with SIGKILL still looks alive to the
others for about 20 s: the executive's call to a dead driver would hang that long. Measured
here with a 3 s lease: a killed node's services vanish after 3.0 s instead of 20.0 s.

``python -m bin_picking.executive.dds_profile PATH [--lease S]`` writes the file; the start
script, the launch file and the tests point every process at it with
:func:`profile_environment`.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

DEFAULT_LEASE = 3.0       # s: a participant silent this long is gone
ANNOUNCE_FRACTION = 1.0 / 3.0
MAX_PARTICIPANTS = 32     # participants per host reached by the unicast discovery
SOCKET_BUFFER = 4194304   # bytes: a whole 300k-point cloud (4.2 MB) fits in the socket
LOCALHOST = '127.0.0.1'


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
      <interfaceWhiteList><address>{LOCALHOST}</address></interfaceWhiteList>
      <maxInitialPeersRange>{MAX_PARTICIPANTS}</maxInitialPeersRange>
      <sendBufferSize>{SOCKET_BUFFER}</sendBufferSize>
      <receiveBufferSize>{SOCKET_BUFFER}</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="bin_picking_udp_localhost" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>bin_picking_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>{LOCALHOST}</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>{LOCALHOST}</address></udpv4></locator>
        </initialPeersList>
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


def profile_environment(path: os.PathLike) -> dict:
    """The environment variables that make a ROS 2 process use the profile at ``path``:
    the profile file (Fast DDS 2.x and 3.x names) and the discovery range under which
    rmw_fastrtps keeps the profile's transports (see the module docstring)."""
    path = str(Path(path).resolve())
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': path, 'FASTDDS_DEFAULT_PROFILES_FILE': path,
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}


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
