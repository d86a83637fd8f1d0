"""``insmapper_node``: surround images in, vectorized map out (docs/spec/ros.md sections 2-3).

The node is wiring plus short callbacks over ROS-free parts: :class:`~insmapper_ros.online.sync.
Synchronizer` forms camera sets in the image callbacks, which also start decoding each queued
image on the :class:`~insmapper_ros.online.frame.FrameAssembler`'s pool
(:meth:`~insmapper_ros.online.frame.FrameAssembler.prefetch`), a
:class:`~insmapper_ros.online.worker.LatestWinsWorker` assembles each set and runs inference
on its own thread (a newer set replaces a waiting one; drops counted), and the assembler names
every camera whose input is unusable, so bad input skips a set and never stops the node.

Outputs carry ``header.stamp`` = the set stamp (the reference camera's stamp) and ``frame_id``
= the ``frame_id`` parameter; ``processing_time_ms`` = receipt of the set's last image ->
publish, on the monotonic wall clock (never sim time).

MapTR's models (docs/node.md, "MapTR models"): ``model.bev_frame`` places their BEV frame
(default, TF frame or numbers) and sets the predictor's ``base_from_bev``; models with the
can_bus MLP get the vector of :func:`~insmapper_ros.online.can_bus.build_can_bus` from the
newest ``can_bus.odometry_topic`` / ``can_bus.imu_topic`` messages (zeros without them), and
/diagnostics names the source. A model without the centerline class says so once at start.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from insmapper_ros.errors import CalibrationError, ConfigError
from insmapper_ros.map_element import CLASS_NAMES
from insmapper_ros.node.calibration import load_extrinsics_file
from insmapper_ros.node.diagnostics import HealthSnapshot, build_entries, entries_to_msg
from insmapper_ros.node.errors import NodeStartError
from insmapper_ros.node.model_loader import LoadedPredictor, load_predictor
from insmapper_ros.node.params import (
    PARAMETERS,
    NodeParams,
    bev_frame_pose,
    typed_value,
    validate,
)
from insmapper_ros.online.can_bus import ImuReading, OdometryReading, build_can_bus
from insmapper_ros.online.frame import (
    FrameAssembler,
    FrameFaults,
    FrameInputs,
    reduced_decode_size,
)
from insmapper_ros.online.stats import Counters, LatencyStats, RateMeter
from insmapper_ros.online.sync import SyncConfig, SyncedSet, Synchronizer
from insmapper_ros.online.worker import LatestWinsWorker
from insmapper_ros.topics import TF_STATIC_TOPIC, optical_frame
from msg_conversions.errors import ConversionError
from msg_conversions.map_elements import elements_to_msg, map_msg_to_markers
from msg_conversions.motion import imu_to_reading, odometry_to_reading
from msg_conversions.time import stamp_to_ns
from msg_conversions.transform import StaticTransformStore, transform_to_matrix
from msg_conversions.types import rclpy_types

NODE_NAME = 'insmapper_node'
OUTPUT_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
TF_STATIC_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL,
                           history=HistoryPolicy.KEEP_LAST)
# input.qos -> the image and CameraInfo subscription profile (docs/node.md, Input QoS).
INPUT_QOS_PROFILES = {
    'sensor_data': qos_profile_sensor_data,
    'reliable': QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST),
}
LOG_THROTTLE_S = 5.0

PredictorFactory = Callable[[NodeParams], LoadedPredictor]


def _default_factory(params: NodeParams) -> LoadedPredictor:
    return load_predictor(params.model_checkpoint, params.model_preset, params.model_device,
                          params.model_precision, params.model_threads)


class InsMapperNode(Node):
    """The mapper node; see the module docstring.

    Args:
        predictor_factory: builds the predictor from the parameters (tests inject a fake one);
            defaults to :func:`~insmapper_ros.node.model_loader.load_predictor`.
        **kwargs: passed to :class:`rclpy.node.Node` (e.g. ``parameter_overrides``).

    Raises:
        NodeStartError: for invalid parameters, an unreadable calibration file or a model that
            does not load, with one line naming what failed.
    """

    def __init__(self, predictor_factory: PredictorFactory | None = None, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # Dynamic typing: the on-set validator checks types itself (and accepts 0 for 0.0),
        # so a YAML value of the wrong type gets a reason instead of a traceback.
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default,
                                   ParameterDescriptor(description=spec.description,
                                                       dynamic_typing=True))
        values = {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}
        try:
            self._params = NodeParams.from_values(values)
        except ConfigError as err:
            raise NodeStartError(f'invalid parameter: {err}') from err
        self._running = True
        self.add_on_set_parameters_callback(self._on_set_parameters)
        p = self._params
        self._types = rclpy_types()
        self._tf = StaticTransformStore()
        self._file_extrinsics: dict[str, np.ndarray] = {}
        if p.calibration_source == 'file':
            try:
                self._file_extrinsics = load_extrinsics_file(p.calibration_file, p.frame_id)
            except CalibrationError as err:
                raise NodeStartError(str(err)) from err
        self._loaded = (predictor_factory or _default_factory)(p)
        log = self.get_logger()
        log.info(f'model: {self._loaded.description} on {self._loaded.device} '
                 f'({self._loaded.load_s:.1f} s to load)')
        if self._loaded.fresh:
            log.warning(f'running {self._loaded.description}')
        self._setup_maptr(p)

        self._sync = Synchronizer(SyncConfig(p.cameras, p.sync_slop_s,
                                             max_lead_s=p.sync_max_lead_s))
        self._sync_lock = threading.Lock()
        # A letterbox model's input size bounds the JPEG decode (docs/model.md, "Fast path").
        model_input = getattr(getattr(self._loaded.predictor, 'config', None), 'input', None)
        decode_min_size = reduced_decode_size(model_input) if p.input_reduced_decode else None
        self._assembler = FrameAssembler(p.cameras, self._extrinsics,
                                         decode_threads=min(len(p.cameras), os.cpu_count() or 1),
                                         max_pixels=p.input_max_image_pixels,
                                         decode_min_size=decode_min_size)
        if decode_min_size is not None:
            log.info('JPEGs decoded at 1/2, 1/4 or 1/8 where that still covers '
                     f'{decode_min_size[0]}x{decode_min_size[1]}, twice the model input '
                     '(input.reduced_decode)')
        self._counters = Counters()
        self._recent_faults = Counters()
        self._last_failure = ''
        self._input_rates = {c: RateMeter() for c in p.cameras}
        self._output_rate = RateMeter()
        self._latency = LatencyStats()
        self._model_time = LatencyStats()
        self._outputs = 0
        self._skipped = 0
        self._same_name_nodes = 1

        self._create_topics(p)
        self._worker: LatestWinsWorker[SyncedSet] = LatestWinsWorker(
            self._process, on_error=self._on_worker_error)
        # A replay that starts over moves /clock back: forget the old timeline's sets.
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False), post_callback=self._on_time_jump)
        # Diagnostics run on the steady clock: they must keep reporting when /clock stops.
        self.create_timer(p.diagnostics_period_s, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        log.info(f'waiting for {len(p.cameras)} cameras ({p.image_transport}) on '
                 f'{p.image_topic(p.cameras[0])} ...; calibration from {p.calibration_source}')

    def _create_topics(self, p: NodeParams) -> None:
        """Output publishers; image, CameraInfo and (for TF calibration) /tf_static inputs."""
        self._pub_elements = self.create_publisher(
            self._types.msg('insmapper_msgs/msg/MapElementArray'), '~/map_elements', OUTPUT_QOS)
        self._pub_markers = self.create_publisher(
            self._types.msg('visualization_msgs/msg/MarkerArray'), '~/markers', OUTPUT_QOS)
        self._pub_diag = self.create_publisher(
            self._types.msg('diagnostic_msgs/msg/DiagnosticArray'), '/diagnostics', 10)
        image_type = self._types.msg('sensor_msgs/msg/CompressedImage'
                                     if p.image_transport == 'compressed'
                                     else 'sensor_msgs/msg/Image')
        info_type = self._types.msg('sensor_msgs/msg/CameraInfo')
        qos = INPUT_QOS_PROFILES[p.input_qos]
        for cam in p.cameras:
            self.create_subscription(image_type, p.image_topic(cam), self._image_cb(cam), qos,
                                     event_callbacks=self._qos_events(cam, p.image_topic(cam)))
            self.create_subscription(info_type, p.camera_info_topic(cam),
                                     self._camera_info_cb(cam), qos,
                                     event_callbacks=self._qos_events(
                                         cam, p.camera_info_topic(cam)))
        if p.calibration_source == 'tf' or self._bev_tf_frame:
            self.create_subscription(self._types.msg('tf2_msgs/msg/TFMessage'), TF_STATIC_TOPIC,
                                     self._tf_static_cb, TF_STATIC_QOS)
        self._create_can_bus_topics(p)

    def _setup_maptr(self, p: NodeParams) -> None:
        """The BEV frame, can_bus inputs and class note of the model (module docstring).

        Raises:
            NodeStartError: for a ``model.bev_frame`` the model cannot take.
        """
        predictor, log = self._loaded.predictor, self.get_logger()
        config = getattr(predictor, 'config', None)
        model_frame = getattr(config, 'bev_frame', 'base_link')
        self._bev_tf_frame = ''
        # '' for a base_link model: /diagnostics reports bev_frame only for the others
        self._bev_description = '' if model_frame == 'base_link' else f'default ({model_frame})'
        if p.model_bev_frame and p.model_bev_frame != p.frame_id:
            if model_frame == 'base_link' or not hasattr(predictor, 'base_from_bev'):
                raise NodeStartError(f'model.bev_frame {p.model_bev_frame!r}: this model '
                                     f'predicts in base_link; leave model.bev_frame empty')
            try:
                pose = bev_frame_pose(p.model_bev_frame)
                if pose is None:
                    self._bev_tf_frame = p.model_bev_frame
                    self._bev_description = f'tf {p.frame_id} <- {p.model_bev_frame}'
                else:
                    predictor.base_from_bev = pose
                    self._bev_description = f'pose {p.model_bev_frame}'
            except ConfigError as err:
                raise NodeStartError(f'model.bev_frame: {err}') from err
        elif p.model_bev_frame and model_frame != 'base_link':
            predictor.base_from_bev = np.eye(4)
            self._bev_description = p.frame_id
        if self._bev_description:
            log.info(f'model BEV frame ({model_frame}): {self._bev_description}')
        self._uses_can_bus = bool(getattr(predictor, 'uses_can_bus', False))
        self._odometry: OdometryReading | None = None
        self._imu: ImuReading | None = None
        self._can_bus_source = 'zeros' if self._uses_can_bus else ''
        topics = [t for t in (p.can_bus_odometry_topic, p.can_bus_imu_topic) if t]
        if topics and not self._uses_can_bus:
            log.info(f'can_bus topics {topics} not subscribed: this model has no can_bus input')
        elif self._uses_can_bus:
            log.info('can_bus from ' + (' and '.join(topics) if topics else
                                        'nothing (zeros): set can_bus.odometry_topic / '
                                        'can_bus.imu_topic to feed it'))
        num_classes = getattr(config, 'num_classes', len(CLASS_NAMES))
        if num_classes < len(CLASS_NAMES):
            log.info(f'model has {num_classes} classes ({", ".join(CLASS_NAMES[:num_classes])}): '
                     f'no {", ".join(CLASS_NAMES[num_classes:])} elements are published')

    def _create_can_bus_topics(self, p: NodeParams) -> None:
        """Odometry and IMU subscriptions for the can_bus (best effort: any publisher connects)."""
        if not self._uses_can_bus:
            return
        if p.can_bus_odometry_topic:
            self.create_subscription(self._types.msg('nav_msgs/msg/Odometry'),
                                     p.can_bus_odometry_topic, self._odometry_cb,
                                     qos_profile_sensor_data)
        if p.can_bus_imu_topic:
            self.create_subscription(self._types.msg('sensor_msgs/msg/Imu'), p.can_bus_imu_topic,
                                     self._imu_cb, qos_profile_sensor_data)

    # -- parameters ---------------------------------------------------------------------------

    def _on_set_parameters(self, parameters: list[Any]) -> SetParametersResult:
        changes = {param.name: param.value for param in parameters}
        reason = validate(changes, running=self._running)
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        updates = {name.replace('.', '_'): typed_value(name, value)
                   for name, value in changes.items() if name.startswith('output.')}
        if updates:
            self._params = dataclasses.replace(self._params, **updates)
        return SetParametersResult(successful=True)

    # -- callbacks ----------------------------------------------------------------------------

    def _qos_events(self, camera: str, topic: str) -> SubscriptionEventCallbacks:
        """Count and name a publisher whose QoS cannot match the subscription's."""
        def incompatible(info: Any) -> None:
            self._fault(camera, 'qos', f'{topic}: a publisher offers a QoS incompatible with '
                                       f'input.qos {self._params.input_qos!r} (policy '
                                       f'{info.last_policy_kind.name}); nothing arrives from it')
        return SubscriptionEventCallbacks(incompatible_qos=incompatible)

    def _image_cb(self, camera: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            receipt_ns = time.monotonic_ns()
            self._input_rates[camera].tick(receipt_ns)
            stamp_ns = stamp_to_ns(msg.header.stamp)
            with self._sync_lock:
                jumps = self._sync.time_jumps
                synced = self._sync.add(camera, stamp_ns, msg, receipt_ns)
                jumped = self._sync.time_jumps != jumps
                failures = self._sync.pop_failures()
                queued = self._sync.holds(camera, msg) or (
                    synced is not None and any(m is msg for m in synced.messages))
            if queued:  # decode it while the rest of its set arrives
                self._assembler.prefetch(camera, msg)
            if jumped:
                self.get_logger().warning(f'{camera}: stamp {stamp_ns} ns: the cameras jumped '
                                          'back in time; synchronisation restarted')
                self._counters.inc('sync/time_jump')
            for failure in failures:
                self._last_failure = failure.reason()
                if failure.camera_fault is not None:
                    self._fault(failure.camera_fault, 'stamp', self._last_failure)
                else:
                    self.get_logger().warning(self._last_failure,
                                              throttle_duration_sec=LOG_THROTTLE_S)
            if synced is not None:
                self._worker.submit(synced)
        return callback

    def _on_time_jump(self, jump: Any) -> None:
        self.get_logger().warning(f'time jumped back by {-jump.delta.nanoseconds / 1e9:.3f} s; '
                                  'resetting synchronisation')
        self._counters.inc('sync/time_jump')
        with self._sync_lock:
            self._sync.reset()

    def _camera_info_cb(self, camera: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            reason = self._assembler.set_camera_info(camera, msg)
            if reason is not None:
                self._fault(camera, 'camera_info', reason)
        return callback

    def _tf_static_cb(self, msg: Any) -> None:
        for stamped in msg.transforms:
            try:
                self._tf.add(stamped.header.frame_id, stamped.child_frame_id,
                             transform_to_matrix(stamped))
            except ConversionError as err:
                self._counters.inc('fault/tf_static')
                self.get_logger().warning(f'/tf_static: {err}',
                                          throttle_duration_sec=LOG_THROTTLE_S)

    def _odometry_cb(self, msg: Any) -> None:
        try:
            self._odometry = odometry_to_reading(msg)
        except ConversionError as err:
            self._counters.inc('fault/can_bus/odometry')
            self.get_logger().warning(f'{self._params.can_bus_odometry_topic}: {err}',
                                      throttle_duration_sec=LOG_THROTTLE_S)

    def _imu_cb(self, msg: Any) -> None:
        try:
            self._imu = imu_to_reading(msg)
        except ConversionError as err:
            self._counters.inc('fault/can_bus/imu')
            self.get_logger().warning(f'{self._params.can_bus_imu_topic}: {err}',
                                      throttle_duration_sec=LOG_THROTTLE_S)

    def _extrinsics(self, camera: str) -> np.ndarray:
        if self._params.calibration_source == 'file':
            if camera not in self._file_extrinsics:
                raise CalibrationError(f'camera {camera!r} is not in calibration file '
                                       f'{self._params.calibration_file!r}')
            return self._file_extrinsics[camera]
        return self._tf.lookup(self._params.frame_id, optical_frame(camera))

    def _fault(self, camera: str, kind: str, message: str) -> None:
        key = f'fault/{kind}/{camera}'
        self._counters.inc(key)
        self._recent_faults.inc(key)
        self.get_logger().warning(f'{camera}: {kind}: {message}',
                                  throttle_duration_sec=LOG_THROTTLE_S)

    # -- worker -------------------------------------------------------------------------------

    def _process(self, synced: SyncedSet) -> None:
        """Decode, check, infer and publish one set (worker thread)."""
        try:
            frame = self._assembler.assemble(synced)
        except FrameFaults as faults:
            self._skipped += 1
            for fault in faults.faults:
                self._fault(fault.camera, fault.kind, fault.message)
            return
        if self._bev_tf_frame and not self._update_bev_frame():
            self._skipped += 1
            return
        self._publish(synced, frame)

    def _update_bev_frame(self) -> bool:
        """Look ``model.bev_frame`` up in /tf_static and set the predictor's ``base_from_bev``.

        Returns:
            False (fault counted as ``fault/bev_frame/<frame>``) when there is no transform yet.
        """
        try:
            pose = self._tf.lookup(self._params.frame_id, self._bev_tf_frame)
        except ConversionError as err:
            self._fault(self._bev_tf_frame, 'bev_frame', f'model.bev_frame: {err}')
            return False
        predictor = self._loaded.predictor
        if not np.array_equal(pose, predictor.base_from_bev):  # type: ignore[attr-defined]
            predictor.base_from_bev = pose  # type: ignore[attr-defined]
        return True

    def _publish(self, synced: SyncedSet, frame: FrameInputs) -> None:
        p = self._params
        start_ns = time.monotonic_ns()
        extra: dict[str, Any] = {}
        if self._uses_can_bus:
            extra['can_bus'], self._can_bus_source = build_can_bus(
                synced.stamp_ns, self._odometry, self._imu, p.can_bus_max_age_s)
        elements = self._loaded.predictor.predict(frame.images, frame.intrinsics,
                                                  frame.base_from_optical,
                                                  p.output_score_threshold,
                                                  p.output_max_elements, **extra)
        model_ms = (time.monotonic_ns() - start_ns) / 1e6
        elements = [e if e.frame_id == p.frame_id else dataclasses.replace(e, frame_id=p.frame_id)
                    for e in elements]
        if not self._running:  # shutting down while the model ran: publishers are going
            return
        msg = elements_to_msg(elements, self._types, synced.stamp_ns, p.frame_id)
        # Measured just before publishing, so message building counts as processing time.
        publish_ns = time.monotonic_ns()
        processing_ms = (publish_ns - synced.last_receipt_ns) / 1e6
        msg.processing_time_ms = processing_ms
        self._pub_elements.publish(msg)
        self._outputs += 1
        self._output_rate.tick(publish_ns)
        self._latency.add_ms(processing_ms)
        self._model_time.add_ms(model_ms)
        # Markers are for people: built after the typed map is out, off its latency path, from
        # the published message's points (published and never changed, so they can be shared).
        if p.output_markers:
            self._pub_markers.publish(map_msg_to_markers(msg, self._types))

    def _on_worker_error(self, synced: SyncedSet, err: BaseException) -> None:
        self._skipped += 1
        self._counters.inc('fault/inference')
        self.get_logger().error(f'set {synced.stamp_ns}: inference failed: '
                                f'{type(err).__name__}: {err}',
                                throttle_duration_sec=LOG_THROTTLE_S)

    # -- diagnostics --------------------------------------------------------------------------

    def health(self, consume_recent: bool = False) -> HealthSnapshot:
        """A snapshot of the node's statistics.

        Args:
            consume_recent: reset the faults-since-last-report counters (the diagnostics timer
                does; other readers leave them).
        """
        now = time.monotonic_ns()
        cams = self._params.cameras
        with self._sync_lock:
            waiting = self._sync.waiting_for()
            formed, failed = self._sync.sets_emitted, self._sync.failed_sets
            late = dict(self._sync.late)
        ages: dict[str, float | None] = {}
        for cam in cams:
            last = self._input_rates[cam].last_ns()
            ages[cam] = None if last is None else (now - last) / 1e9
        recent = self._recent_faults.snapshot()
        if consume_recent:
            for key, value in recent.items():
                self._recent_faults.inc(key, -value)
        return HealthSnapshot(
            cameras=cams,
            input_rate_hz={c: self._input_rates[c].rate_hz(now) for c in cams},
            last_image_age_s=ages,
            silent_after_s=max(1.0, 2.0 * self._params.diagnostics_period_s),
            sets_formed=formed, sets_failed=failed, waiting_for=waiting, late=late,
            last_failure=self._last_failure,
            faults=self._counters.snapshot(),
            sets_dropped=self._worker.dropped, sets_skipped=self._skipped,
            outputs=self._outputs, output_rate_hz=self._output_rate.rate_hz(now),
            latency=self._latency.summary(), model_time=self._model_time.summary(),
            model_device=self._loaded.device, model_description=self._loaded.description,
            recent_faults={k: v for k, v in recent.items() if v > 0},
            same_name_nodes=self._same_name_nodes,
            can_bus=self._can_bus_source, bev_frame=self._bev_description,
        )

    def _check_same_name(self) -> None:
        """Warn when another node in the graph has this node's name (as ``ros2 node list``)."""
        me = (self.get_name(), self.get_namespace())
        count = sum(1 for entry in self.get_node_names_and_namespaces() if entry == me)
        if count > 1 and count != self._same_name_nodes:
            full = me[1].rstrip('/') + '/' + me[0]
            self.get_logger().warning(
                f'{count} nodes in the graph are named {full}: their outputs interleave on the '
                'same topics and parameters, services and diagnostics are ambiguous; give each '
                'a unique name (--ros-args -r __node:=<name>)')
        self._same_name_nodes = count

    def _publish_diagnostics(self) -> None:
        self._check_same_name()
        entries = build_entries(self.health(consume_recent=True), NODE_NAME)
        stamp_ns = self.get_clock().now().nanoseconds
        self._pub_diag.publish(entries_to_msg(entries, self._types, stamp_ns, NODE_NAME))

    def destroy_node(self) -> None:
        """Stop the worker (waiting for a running inference), then destroy the node."""
        self._running = False
        worker = getattr(self, '_worker', None)
        if worker is not None:
            worker.stop(timeout_s=10.0)
            self._assembler.close()
        super().destroy_node()
