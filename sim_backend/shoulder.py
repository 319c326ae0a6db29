"""The shoulder as a ball in a cup, held in it only by the tendons' pull and the cup's contact.

The Myorobotics arm's shoulder is a ball-in-socket joint: a 40 mm ball knob (Ganter DIN 319-KU-40-M10-E,
MyoArm V1.2 bill of materials, Myorobotics toolkit documentation) in a cup under the scapula, with no
ligament: when the tendons go slack the arm's weight pulls the ball out, which is how the real arm
dislocates (Der & Martius). ``make_socket`` turns the model's spring-held humeral head (three slide
joints with springs under the ball joint) into that: the springs go, the ball gets its real size, and
the cup is a ring of small spheres at its rim, each a contact pair with the ball and nothing else (every
other geom of the arm keeps contact off).

Why a ring and not a whole cup: a frictionless spherical cup reaching ``rim_deg`` from its top pushes
on the ball along normals from 0 to ``rim_deg`` off the vertical; a ring at the rim pushes along normals
at ``rim_deg``, and both can hold exactly the pulls whose direction lies within ``rim_deg`` of straight
up. Pulled up and sideways within that cone the ball stays seated; let go (or pulled outside it) it
leaves. The ring needs a tenth of the contacts a shell of beads does (the socket would otherwise halve
the lockstep speed). Friction in the cup is lumped into the head's damping.

The cup's depth is not public: ``rim_deg`` is an assumption, stated as one (docs/virtual-arm.md).
"""

from __future__ import annotations

import math

import mujoco
from pydantic import Field

from myod.config import ConfigModel

BALL_RADIUS_M = 0.020  # the ball knob's 40 mm diameter
# Hard contact: MuJoCo's default (a 20 ms time constant) lets the tendons' few hundred newtons press the
# ball 5 mm into the rim and then through it; 2 ms is the stiffest two 1 ms steps resolve.
CONTACT_SOLREF = [0.002, 1.0]
CONTACT_SOLIMP = [0.95, 0.99, 0.0005, 0.5, 2.0]


class SocketOptions(ConfigModel):
    """The cup the ball sits in (``backend.options.shoulder: socket``)."""

    rim_deg: float = Field(default=55.0, ge=10.0, le=85.0, description="the cup's rim, in degrees from its top "
                           "(90: a half sphere); the pull on the ball must stay within this of straight up. "
                           "Not public: assumed")
    clearance_m: float = Field(default=0.0005, ge=0.0, le=0.005, description="between the ball and the cup")
    bead_radius_m: float = Field(default=0.004, ge=0.001, le=0.01, description="the spheres the rim is made of")
    damping_n_s_m: float = Field(default=2.0, ge=0.0, le=100.0, description="of the ball's sliding (friction "
                                 "in the cup, lumped)")
    travel_m: float = Field(default=0.06, gt=0.0, le=0.2, description="how far the head can leave the cup at "
                            "most (the tendons' own length bounds it on the robot)")


def make_socket(spec: mujoco.MjSpec, options: SocketOptions) -> list[str]:
    """Rebuild the humeral head's mount in ``spec`` as a ball in a cup; the rim's geom names."""
    for name in ("shoulder_dx", "shoulder_dy", "shoulder_dz"):
        joint = spec.joint(name)
        joint.stiffness = [0.0, 0.0, 0.0]  # no spring: only tendons and contact hold the head
        joint.damping = [options.damping_n_s_m, 0.0, 0.0]
        joint.range = [-options.travel_m, options.travel_m]
    ball = spec.body("humeral_head").first_geom()
    ball.name, ball.size = "humeral_head/ball", [BALL_RADIUS_M, 0.0, 0.0]
    scapula = spec.body("scapula")
    bead = options.bead_radius_m
    radius = BALL_RADIUS_M + options.clearance_m + bead  # the beads' centres, from the ball's
    polar = math.radians(options.rim_deg)
    around = max(6, math.ceil(2 * math.pi * radius * math.sin(polar) / (1.8 * bead)))  # gaps < the bead
    names = []
    for k in range(around):
        azimuth = 2 * math.pi * k / around
        geom = scapula.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[bead, 0, 0], contype=0, conaffinity=0,
                                rgba=[0.5, 0.5, 0.55, 1],
                                pos=[radius * math.sin(polar) * math.cos(azimuth),
                                     radius * math.sin(polar) * math.sin(azimuth), radius * math.cos(polar)])
        geom.name = f"socket/bead{k}"
        names.append(geom.name)
        spec.add_pair(geomname1=ball.name, geomname2=geom.name, condim=1, solref=CONTACT_SOLREF,
                      solimp=CONTACT_SOLIMP)
    spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)  # only the pairs above collide
    return names


def ball_out_m(options: SocketOptions) -> float:
    """How far the ball's centre has dropped when its top passes below the rim's inner edge: out of the
    cup, nothing holds it sideways any more. The geometric dislocation threshold."""
    radius = BALL_RADIUS_M + options.clearance_m + options.bead_radius_m
    rim_inner_z = radius * math.cos(math.radians(options.rim_deg)) - options.bead_radius_m
    return BALL_RADIUS_M - rim_inner_z
