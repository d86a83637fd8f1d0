"""A lockstep replay's checks on its peer, the mapper node (issue 14 item 5).

:mod:`insmapper_ros.node.replay` waits for the node only this long and fails naming what is
wrong instead of waiting for outputs that cannot come: no node (:func:`wait_for_node`), a node
that exits or leaves (:func:`peer_check`, polled every :data:`PEER_CHECK_PERIOD_S`), a node
waiting for a camera the bag lacks (:func:`check_node_cameras`; paced replays only warn,
:func:`warn_missing_cameras`). The node's subscriptions are read from the ROS graph, where they
arrive one by one, so a list counts once it held for :data:`GRAPH_SETTLE_S`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from insmapper_ros.errors import DataError
from insmapper_ros.node.errors import NodeUnavailableError
from insmapper_ros.topics import image_cameras

if TYPE_CHECKING:
    from insmapper_ros.node.replay import Player, ReplayConfig

# How often a lockstep wait checks that the node is still there.
PEER_CHECK_PERIOD_S = 0.5
# A node's subscriptions reach the ROS graph one by one: its list counts once unchanged this long.
GRAPH_SETTLE_S = 0.5


def peer_check(player: Player, config: ReplayConfig,
                node_gone: Callable[[], str | None] | None) -> Callable[[], None]:
    """A callable raising :class:`NodeUnavailableError` once the node is gone."""
    topic = f'/{config.node_name}/map_elements'

    def check() -> None:
        reason = node_gone() if node_gone is not None else None
        if reason:
            raise NodeUnavailableError(reason)
        if player.count_publishers(topic) == 0:
            raise NodeUnavailableError(f'{config.node_name} went away: nothing publishes '
                                       f'{topic} any more')
    return check


def wait_for_node(player: Player, config: ReplayConfig,
                   node_gone: Callable[[], str | None] | None) -> None:
    """Lockstep: wait for the node's output publisher, at most ``discovery_timeout_s``."""
    topic = f'/{config.node_name}/map_elements'
    deadline = time.monotonic() + config.discovery_timeout_s
    while player.count_publishers(topic) == 0:
        reason = node_gone() if node_gone is not None else None
        if reason:
            raise NodeUnavailableError(reason)
        if time.monotonic() > deadline:
            domain = os.environ.get('ROS_DOMAIN_ID', '0')
            raise NodeUnavailableError(
                f'no node publishes {topic} after {config.discovery_timeout_s:g} s: start '
                f'{config.node_name} (ROS_DOMAIN_ID {domain}) before a lockstep replay')
        time.sleep(0.05)


def check_node_cameras(player: Player, config: ReplayConfig, check_peer: Callable[[], None],
                        log: Callable[[str], None]) -> None:
    """Lockstep: name the image topics the node subscribes to that the bag lacks.

    Raises:
        DataError: naming those topics and their cameras.
        NodeUnavailableError: from ``check_peer``.
    """
    node_topics = _settled_node_image_topics(player, config.discovery_timeout_s, check_peer)
    if not node_topics:
        log(f'warning: {config.node_name} subscribes to no camera image topic after '
            f'{config.discovery_timeout_s:g} s')
    problem = _missing_camera_topics(player, config, node_topics)
    if problem:
        raise DataError(problem)
    player.wait_discovery(node_topics, config.discovery_timeout_s, check_peer)


def _settled_node_image_topics(player: Player, timeout_s: float,
                               check_peer: Callable[[], None] | None = None) -> list[str]:
    """The node's image subscriptions once the same non-empty list held for GRAPH_SETTLE_S.

    Returns what was seen last (maybe []) when ``timeout_s`` passes first.
    """
    deadline = time.monotonic() + timeout_s
    last, since = player.node_image_topics(), time.monotonic()
    while time.monotonic() < deadline:
        if last and time.monotonic() - since >= GRAPH_SETTLE_S:
            break
        if check_peer is not None:
            check_peer()
        time.sleep(0.05)
        topics = player.node_image_topics()
        if topics != last:
            last, since = topics, time.monotonic()
    return last


def warn_missing_cameras(player: Player, config: ReplayConfig,
                          log: Callable[[str], None]) -> None:
    """Paced: warn when the node (if it shows up within 5 s) waits for a camera the bag lacks."""
    wait_s = min(config.discovery_timeout_s, 5.0)
    deadline = time.monotonic() + wait_s
    topic = f'/{config.node_name}/map_elements'
    while player.count_publishers(topic) == 0:
        if time.monotonic() > deadline:
            return
        time.sleep(0.05)
    problem = _missing_camera_topics(player, config, _settled_node_image_topics(player, wait_s))
    if problem:
        log(f'warning: {problem}; it will produce no output')


def _missing_camera_topics(player: Player, config: ReplayConfig,
                           node_topics: list[str]) -> str | None:
    """What the bag lacks of the node's image topics (a sentence), or None."""
    missing = [t for t in node_topics if t not in player.topics]
    if not missing:
        return None
    cameras = sorted(image_cameras(missing).values())
    have = sorted(image_cameras(list(player.topics)).values())
    return (f'bag {str(config.bag)!r} has no {", ".join(missing)}: {config.node_name} waits '
            f'for camera(s) {cameras}, the bag has {have}')
