"""Record a run as ROS 2 messages in one MCAP file (Foxglove, ``ros2 bag``, ``mcap`` readers).

The executive writes what one EmptyBasket run saw and did (``record_file`` parameter, or
``--record FILE.mcap`` of the start script and ``record:=FILE.mcap`` of the launch file):

| topic | type | one message per |
| --- | --- | --- |
| ``/bin_picking/capture_cloud`` | sensor_msgs/msg/PointCloud2 | capture (world frame) |
| ``/bin_picking/object_cloud`` | sensor_msgs/msg/PointCloud2 | basket detection |
| ``/bin_picking/basket`` | bin_picking_interfaces/msg/Basket | detection that found one |
| ``/bin_picking/planned_grasps`` | geometry_msgs/msg/PoseArray | plan call (ranked TCPs) |
| ``/bin_picking/planned_grasp`` | bin_picking_interfaces/msg/Grasp | planned grasp |
| ``<planner or detector>/markers`` | visualization_msgs/msg/MarkerArray | marker message seen |
| ``/bin_picking/executed_grasp`` | bin_picking_interfaces/msg/Grasp | executed grasp |
| ``/bin_picking/executed_grasp_pose`` | geometry_msgs/msg/PoseStamped | executed grasp |
| ``/bin_picking/attempt`` | bin_picking_interfaces/action/EmptyBasket_Feedback | attempt/event |
| ``/bin_picking/result`` | bin_picking_interfaces/action/EmptyBasket_Result | run |

Messages are serialised by rclpy (CDR, what a ROS 2 publisher sends); each channel's schema
is the ``ros2msg`` definition text of its type with every nested type appended, as rosbag2's
MCAP storage writes it. The profile is ``ros2``. Log times are the wall clock (ns).
"""
from __future__ import annotations

import importlib
import os
import re
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

from rclpy.serialization import serialize_message

# IDL names of rclpy's get_fields_and_field_types() -> .msg primitive names
_PRIMITIVES = {
    'boolean': 'bool', 'octet': 'byte', 'char': 'char', 'float': 'float32',
    'double': 'float64', 'long double': 'float64', 'int8': 'int8', 'uint8': 'uint8',
    'int16': 'int16', 'uint16': 'uint16', 'int32': 'int32', 'uint32': 'uint32',
    'int64': 'int64', 'uint64': 'uint64', 'string': 'string', 'wstring': 'wstring',
}
_SEPARATOR = '=' * 80


def type_name(message_type) -> str:
    """``pkg/msg/Type`` (or ``pkg/srv/Type_Request``, ``pkg/action/Type_Feedback``) of a
    generated rclpy message class."""
    module = message_type.__module__.split('.')
    return f'{module[0]}/{module[1]}/{message_type.__name__}'


def _message_class(name: str):
    """The rclpy class of ``pkg/Type`` or ``pkg/msg/Type``."""
    parts = name.split('/')
    package, kind, cls = (parts[0], 'msg', parts[1]) if len(parts) == 2 else parts
    return getattr(importlib.import_module(f'{package}.{kind}'), cls)


def _field_type(idl: str) -> Tuple[str, Optional[str]]:
    """(.msg type text, nested ``pkg/.../Type`` or None) of one IDL field type."""
    suffix = ''
    match = re.fullmatch(r'sequence<(.+?)(?:, (\d+))?>', idl)
    if match:
        idl, bound = match.group(1), match.group(2)
        suffix = f'[<={bound}]' if bound else '[]'
    else:
        match = re.fullmatch(r'(.+)\[(\d+)\]', idl)
        if match:
            idl, suffix = match.group(1), f'[{match.group(2)}]'
    match = re.fullmatch(r'(w?string)<(\d+)>', idl)
    if match:
        return f'{match.group(1)}<={match.group(2)}{suffix}', None
    if idl in _PRIMITIVES:
        return _PRIMITIVES[idl] + suffix, None
    parts = idl.split('/')
    short = f'{parts[0]}/{parts[-1]}'
    return short + suffix, idl


def message_definition(message_type) -> str:
    """The ``ros2msg`` schema text of ``message_type``: its fields, then every nested type
    after a separator line and ``MSG: pkg/Type`` (depth first, each type once)."""
    def fields(cls) -> Tuple[List[str], List[str]]:
        lines, nested = [], []
        for name, idl in cls.get_fields_and_field_types().items():
            text, inner = _field_type(idl)
            lines.append(f'{text} {name}')
            if inner is not None:
                nested.append(inner)
        return lines, nested

    lines, pending = fields(message_type)
    blocks = ['\n'.join(lines)]
    seen = set()
    while pending:
        name = pending.pop(0)
        parts = name.split('/')
        short = f'{parts[0]}/{parts[-1]}'
        if short in seen:
            continue
        seen.add(short)
        inner_lines, inner_nested = fields(_message_class(name))
        blocks.append(f'{_SEPARATOR}\nMSG: {short}\n' + '\n'.join(inner_lines))
        pending.extend(inner_nested)
    return '\n'.join(blocks) + '\n'


class RunRecorder:
    """An open MCAP file; ``write(topic, message)`` from any thread; ``close()`` at the end."""

    def __init__(self, path: os.PathLike) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.path, 'wb')
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile='ros2', library='bin_picking executive recorder')
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._sequence = 0
        self.counts: Dict[str, int] = {}
        self._lock = threading.Lock()
        self._closed = False

    def _channel(self, topic: str, message_type) -> int:
        name = type_name(message_type)
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding='ros2msg',
                data=message_definition(message_type).encode())
        key = f'{topic} {name}'
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=self._schemas[name])
        return self._channels[key]

    def write(self, topic: str, message, stamp_ns: Optional[int] = None) -> None:
        """Append ``message`` on ``topic`` (log time: now, or ``stamp_ns``). Ignored after
        close (a marker arriving late)."""
        data = serialize_message(message)
        now = time.time_ns() if stamp_ns is None else int(stamp_ns)
        with self._lock:
            if self._closed:
                return
            channel = self._channel(topic, type(message))
            self._sequence += 1
            self._writer.add_message(channel_id=channel, log_time=now, publish_time=now,
                                     data=data, sequence=self._sequence)
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> Dict[str, int]:
        """Write the summary and close the file; return messages per topic."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._writer.finish()
                self._stream.close()
        return dict(self.counts)


def numbered_path(path: os.PathLike, run: int) -> Path:
    """``run.mcap`` for the first run of a node, ``run_2.mcap``, ``run_3.mcap``, ... after it
    (a second goal does not overwrite the first one's recording)."""
    path = Path(path)
    return path if run <= 1 else path.with_name(f'{path.stem}_{run}{path.suffix}')


class ExecutiveRecording:
    """What the executive node records, run by run (see the module docstring's table).

    ``path`` empty: every method does nothing. Marker topics (``<planner>/markers`` of the
    planner services' nodes, ``<detector>/basket_markers``) are subscribed at construction.
    """

    def __init__(self, node, path: str, planner_services: Dict[str, str],
                 detector_service: str, callback_group=None) -> None:
        self.node = node
        self.path = path
        self.recorder: Optional[RunRecorder] = None
        self.runs = 0
        self._subscriptions = []
        if not path:
            return
        from visualization_msgs.msg import MarkerArray

        topics = [_node_of(service) + '/markers' for service in planner_services.values()]
        topics.append(_node_of(detector_service) + '/basket_markers')
        for topic in topics:
            resolved = node.resolve_topic_name(topic)
            self._subscriptions.append(node.create_subscription(
                MarkerArray, resolved, lambda message, t=resolved: self._write(t, message), 10,
                callback_group=callback_group))

    def _write(self, topic: str, message) -> None:
        recorder = self.recorder
        if recorder is not None:
            recorder.write(topic, message)

    def start_run(self) -> Optional[Path]:
        """Open the file of the next run; return its path (None: not recording)."""
        if not self.path:
            return None
        self.runs += 1
        path = numbered_path(Path(self.path).expanduser(), self.runs)
        self.recorder = RunRecorder(path)
        return path

    def end_run(self, result=None) -> Dict[str, int]:
        """Write the run's result message, close the file; return messages per topic."""
        recorder, self.recorder = self.recorder, None
        if recorder is None:
            return {}
        if result is not None:
            recorder.write('/bin_picking/result', result)
        return recorder.close()

    def perception(self, capture_reply, detection_reply) -> None:
        """The captured cloud, the object cloud and (when found) the basket."""
        self._write('/bin_picking/capture_cloud', capture_reply.cloud)
        self._write('/bin_picking/object_cloud', detection_reply.object_cloud)
        if detection_reply.basket_found:
            self._write('/bin_picking/basket', detection_reply.basket)

    def plan(self, response) -> None:
        """The planned grasps of one PlanGrasps reply, ranked: poses and whole messages."""
        if self.recorder is None:
            return
        from geometry_msgs.msg import PoseArray

        grasps = list(response.grasps)
        header = grasps[0].header if grasps else None
        poses = PoseArray(poses=[grasp.pose for grasp in grasps])
        if header is not None:
            poses.header = header
        self._write('/bin_picking/planned_grasps', poses)
        for grasp in grasps:
            self._write('/bin_picking/planned_grasp', grasp)

    def executed(self, grasp_message, pose_stamped) -> None:
        """The grasp sent to the driver for execution."""
        self._write('/bin_picking/executed_grasp', grasp_message)
        self._write('/bin_picking/executed_grasp_pose', pose_stamped)

    def attempt(self, feedback_message) -> None:
        """One attempt or event of the run (the action's feedback message)."""
        self._write('/bin_picking/attempt', feedback_message)


def _node_of(service_name: str) -> str:
    """``/haf_grasp_planner/plan_grasps`` -> ``/haf_grasp_planner``."""
    head, _, _ = service_name.rstrip('/').rpartition('/')
    return head or '/'
