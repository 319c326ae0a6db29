"""A technician's hand for the virtual arm: it takes the arm through its working range, slowly, while the
tendons follow at pretension (``myod calibrate --ranges guided``).

A tendon whose spring is stiff cannot show the arm's travel when it is moved alone: a millimetre of its
own travel changes its tension by several newtons before the arm moves. On the robot a technician moves
the arm by hand with every tendon following at constant tension, and each motor's excursion is the
change of its tendon's path over the poses visited. This is that hand: the shoulder raised in each of
``directions`` azimuths to ``elevation_deg`` and back, first with the elbow straight, then bent to
``elbow_deg``; the elbow bent and straightened between. The pose is imposed (as a stand holds the arm);
the humeral head stays free in its cup.

``poses`` lists the extremes the hand visits, so the model's own geometry gives the known answer
(``sim_backend.truth.guided_travel``).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from pydantic import Field

from myod.config import ConfigModel


class GuideOptions(ConfigModel):
    """Where the virtual hand takes the arm (``backend.options.guide``)."""

    after_stand_s: float = Field(default=8.0, ge=0.0, le=600.0, description="the hand takes the arm this long "
                                 "after it leaves its stand (myod calibrate rests it 10 s, then the tendons follow)")
    hold_s: float = Field(default=4.0, ge=0.0, le=600.0, description="the hand holds the arm hanging this long "
                          "before it moves it")
    let_go_s: float = Field(default=20.0, ge=0.0, le=600.0, description="after the moves, the hand holds the arm "
                            "hanging this long (while the tendons go back to their zeros), then lets go")
    elevation_deg: float = Field(default=20.0, ge=0.0, le=90.0, description="how far the shoulder is raised "
                                 "from hanging, in every direction")
    directions: int = Field(default=8, ge=1, le=36, description="azimuths the shoulder is raised in, evenly "
                            "spaced from the front")
    elbow_deg: float = Field(default=45.0, ge=0.0, le=140.0, description="how far the elbow is bent for the "
                             "second round (the model's range is 0 to 140)")
    segment_s: float = Field(default=8.0, gt=0.5, le=120.0, description="one raise and return (the hand is "
                             "slow, so the tendons can follow)")

    def segments(self) -> list[tuple[float, float, float, float]]:
        """(azimuth rad, elevation rad, elbow rad at the start, elbow rad at the end) of each segment."""
        elevation, elbow = math.radians(self.elevation_deg), math.radians(self.elbow_deg)
        out = []
        for bent in (0.0, elbow):
            out.append((0.0, 0.0, 0.0 if bent else elbow, bent))  # bend or straighten the elbow, shoulder hanging
            out += [(2 * math.pi * k / self.directions, elevation, bent, bent) for k in range(self.directions)]
        out.append((0.0, 0.0, elbow, 0.0))
        return out[1:]  # it starts straight

    @property
    def moving_s(self) -> float:
        """From the hand's first move to its last."""
        return len(self.segments()) * self.segment_s

    @property
    def duration_s(self) -> float:
        """From taking the arm to letting it go."""
        return self.hold_s + self.moving_s + self.let_go_s

    def pose(self, t: float) -> tuple[float, float, float]:
        """(azimuth, elevation, elbow) in rad ``t`` seconds after the hand took the arm; hanging and straight
        before and after its moves. Each segment raises (or bends) along a raised cosine and returns, so the
        hand starts and stops gently."""
        segments = self.segments()
        t -= self.hold_s
        k = int(t // self.segment_s)
        if t < 0 or k >= len(segments):
            return 0.0, 0.0, 0.0
        azimuth, elevation, elbow_from, elbow_to = segments[k]
        phase = (t - k * self.segment_s) / self.segment_s
        if elbow_from != elbow_to:  # a one-way elbow move
            return azimuth, 0.0, elbow_from + (elbow_to - elbow_from) * 0.5 * (1 - math.cos(math.pi * phase))
        return azimuth, elevation * 0.5 * (1 - math.cos(2 * math.pi * phase)), elbow_from

    def poses(self) -> list[tuple[float, float, float]]:
        """Every pose the hand passes through, finely enough for a path's extremes (1/40 of a segment)."""
        step = self.segment_s / 40
        return [self.pose(self.hold_s + i * step) for i in range(int(round(self.moving_s / step)) + 1)]


def shoulder_quat(azimuth: float, elevation: float) -> np.ndarray:
    """The ball joint's rotation that raises the hanging arm by ``elevation`` towards ``azimuth`` (from +x, the
    front, towards +y): about the horizontal axis perpendicular to that direction."""
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.array([math.sin(azimuth), -math.cos(azimuth), 0.0]), elevation)
    return quat
