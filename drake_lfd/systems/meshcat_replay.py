"""Meshcat for a diagram: bound to localhost, the scene visualized and recorded, the replay written as HTML."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Role

from drake_lfd.files import write_atomic
from drake_lfd.systems.lfd import TICK_HZ


def make_meshcat(host: str = "localhost") -> Meshcat:
    """A Meshcat server bound to ``host`` (Drake's default is every interface; ours is localhost only)."""
    params = MeshcatParams()
    params.host = host
    return Meshcat(params)


@dataclass
class MeshcatReplay:
    """The Meshcat, its visualizer, and whether the run is recorded into the visualizer's animation."""

    meshcat: Meshcat
    visualizer: MeshcatVisualizer
    record: bool = True

    def start(self) -> None:
        """Before the run: start recording (frames at the visualizer's publish period)."""
        if self.record:
            self.visualizer.StartRecording(False)

    def finish(self) -> None:
        """After the run: stop and publish the recording (it becomes the replay's animation)."""
        if self.record:
            self.visualizer.StopRecording()
            self.visualizer.PublishRecording()

    def write_html(self, path) -> None:
        """The replay as one self-contained HTML file (viewable offline), written atomically."""
        write_atomic(path, self.meshcat.StaticHtml())


def add_meshcat_replay(builder, query_object, *, host: str = "localhost", record: bool = True, camera=None,
                       publish_period: float = 1.0 / TICK_HZ, meshcat: Meshcat | None = None) -> MeshcatReplay:
    """A :func:`make_meshcat` and a MeshcatVisualizer of the illustration geometry behind ``query_object``.

    ``query_object``: a SceneGraph's query output port (a station's ``query_object``) or the SceneGraph.

    ``camera``: ``(position, target)`` in the world frame, where the replay opens.
    ``record``: record the run (:meth:`MeshcatReplay.start` / ``finish``) for :meth:`MeshcatReplay.write_html`.
    ``meshcat``: an existing Meshcat to use (e.g. one whose page already has the run's controls).
    """
    meshcat = make_meshcat(host) if meshcat is None else meshcat
    params = MeshcatVisualizerParams()
    params.publish_period = publish_period
    params.role = Role.kIllustration
    visualizer = MeshcatVisualizer.AddToBuilder(builder, query_object, meshcat, params)
    if camera is not None:
        meshcat.SetCameraPose(np.asarray(camera[0], float), np.asarray(camera[1], float))
    return MeshcatReplay(meshcat, visualizer, record)
