"""Physical figures of the Booster T1, one row per body.

Transcribed from MuJoCo Menagerie's ``booster_t1`` model (Apache-2.0), which derives
from Booster Robotics' public URDF. Units: metres, radians, kilograms, N m.
Rows are in kinematic-tree order: a parent always precedes its children.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class JointFigure:
  name: str
  axis: tuple[float, float, float]
  range: tuple[float, float]
  torque_limit: float


@dataclass(frozen=True)
class GeomFigure:
  type: str
  """MJCF geom type: box, cylinder or sphere."""
  size: tuple[float, ...]
  pos: tuple[float, float, float]
  quat: tuple[float, float, float, float]


@dataclass(frozen=True)
class BodyFigure:
  name: str
  parent: str
  """Parent body name; empty for the floating trunk."""
  pos: tuple[float, float, float]
  quat: tuple[float, float, float, float]
  inertial_pos: tuple[float, float, float]
  inertial_quat: tuple[float, float, float, float]
  mass: float
  diag_inertia: tuple[float, float, float]
  joint: JointFigure | None
  collision_geoms: tuple[GeomFigure, ...]


BODIES: tuple[BodyFigure, ...] = (
  BodyFigure(
    "Trunk",
    "",
    (0.0, 0.0, 0.7),
    (1.0, 0.0, 0.0, 0.0),
    (0.0551365, -1.42058e-06, 0.105062),
    (0.99996, 1.40561e-05, -0.00899532, -1.39249e-05),
    11.7,
    (0.0915404, 0.0767787, 0.0556055),
    None,
    (GeomFigure("box", (0.075, 0.1, 0.15), (0.06, 0.0, 0.12), (1.0, 0.0, 0.0, 0.0)),),
  ),
  BodyFigure(
    "H1",
    "Trunk",
    (0.0625, 0.0, 0.243),
    (1.0, 0.0, 0.0, 0.0),
    (-0.000508, -0.001403, 0.057432),
    (0.763881, -0.0132172, 0.00173419, 0.645219),
    0.44391,
    (0.000241549, 0.00022351, 0.000149941),
    JointFigure("AAHead_yaw", (0.0, 0.0, 1.0), (-1.57, 1.57), 7.0),
    (),
  ),
  BodyFigure(
    "H2",
    "H1",
    (0.0, 0.0, 0.06185),
    (1.0, 0.0, 0.0, 0.0),
    (0.007802, 0.001262, 0.098631),
    (0.988453, 0.106172, -0.0745686, -0.0782786),
    0.631019,
    (0.00203553, 0.00192467, 0.00172381),
    JointFigure("Head_pitch", (0.0, 1.0, 0.0), (-0.35, 1.22), 7.0),
    (GeomFigure("sphere", (0.08,), (0.01, 0.0, 0.11), (1.0, 0.0, 0.0, 0.0)),),
  ),
  BodyFigure(
    "AL1",
    "Trunk",
    (0.0575, 0.1063, 0.219),
    (1.0, 0.0, 0.000440565, 0.0),
    (-0.000677, 0.044974, 0.0),
    (0.50423, 0.495734, -0.50423, 0.495734),
    0.53,
    (0.001367, 0.00129329, 0.000292711),
    JointFigure("Left_Shoulder_Pitch", (0.0, 1.0, 0.0), (-3.31, 1.22), 18.0),
    (),
  ),
  BodyFigure(
    "AL2",
    "AL1",
    (0.0, 0.047, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (0.003862, 0.037976, 0.0),
    (0.487991, 0.511727, -0.487991, 0.511727),
    0.16,
    (0.000401, 0.00034538, 0.00017662),
    JointFigure("Left_Shoulder_Roll", (1.0, 0.0, 0.0), (-1.74, 1.57), 18.0),
    (),
  ),
  BodyFigure(
    "AL3",
    "AL2",
    (0.00025, 0.0605, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (0.0, 0.085353, -9.9e-05),
    (0.70641, 0.707803, 0.0, 0.0),
    1.02,
    (0.012869, 0.012798, 0.000620953),
    JointFigure("Left_Elbow_Pitch", (0.0, 1.0, 0.0), (-2.27, 2.27), 18.0),
    (
      GeomFigure(
        "cylinder", (0.03, 0.075), (0.0, 0.05, 0.0), (0.707105, 0.707108, 0.0, 0.0)
      ),
    ),
  ),
  BodyFigure(
    "left_hand_link",
    "AL3",
    (0.0, 0.1471, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (-0.000108, 0.109573, 0.000591),
    (0.707866, 0.706347, -5.22939e-05, -0.000214913),
    0.327214,
    (0.008159, 0.00813104, 0.000214962),
    JointFigure("Left_Elbow_Yaw", (0.0, 0.0, 1.0), (-2.44, 0.0), 18.0),
    (
      GeomFigure(
        "cylinder", (0.03, 0.0875), (0.0, 0.13, 0.0), (0.707105, 0.707108, 0.0, 0.0)
      ),
    ),
  ),
  BodyFigure(
    "AR1",
    "Trunk",
    (0.0575, -0.1063, 0.219),
    (1.0, 0.0, 0.000440565, 0.0),
    (-0.000677, -0.044974, 0.0),
    (0.50423, 0.495734, -0.50423, 0.495734),
    0.53,
    (0.001367, 0.00129329, 0.000292711),
    JointFigure("Right_Shoulder_Pitch", (0.0, 1.0, 0.0), (-3.31, 1.22), 18.0),
    (),
  ),
  BodyFigure(
    "AR2",
    "AR1",
    (0.0, -0.047, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (0.003862, -0.037976, 0.0),
    (0.511727, 0.487991, -0.511727, 0.487991),
    0.16,
    (0.000401, 0.00034538, 0.00017662),
    JointFigure("Right_Shoulder_Roll", (1.0, 0.0, 0.0), (-1.57, 1.74), 18.0),
    (),
  ),
  BodyFigure(
    "AR3",
    "AR2",
    (0.00025, -0.0605, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (0.0, -0.085353, -9.9e-05),
    (0.707803, 0.70641, 0.0, 0.0),
    1.02,
    (0.012869, 0.012798, 0.000620953),
    JointFigure("Right_Elbow_Pitch", (0.0, 1.0, 0.0), (-2.27, 2.27), 18.0),
    (
      GeomFigure(
        "cylinder", (0.03, 0.075), (0.0, -0.05, 0.0), (0.707105, 0.707108, 0.0, 0.0)
      ),
    ),
  ),
  BodyFigure(
    "right_hand_link",
    "AR3",
    (0.0, -0.1471, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (-0.000108, -0.109573, 0.000591),
    (0.706347, 0.707866, 0.000214913, 5.22939e-05),
    0.327214,
    (0.008159, 0.00813104, 0.000214962),
    JointFigure("Right_Elbow_Yaw", (0.0, 0.0, 1.0), (0.0, 2.44), 18.0),
    (
      GeomFigure(
        "cylinder", (0.03, 0.0875), (0.0, -0.13, 0.0), (0.707105, 0.707108, 0.0, 0.0)
      ),
    ),
  ),
  BodyFigure(
    "Waist",
    "Trunk",
    (0.0625, 0.0, -0.1155),
    (1.0, 0.0, 0.0, 0.0),
    (0.002284, 3e-06, 0.007301),
    (0.983649, 0.000360386, -0.180076, 0.00269791),
    2.581,
    (0.00536742, 0.005299, 0.00474258),
    JointFigure("Waist", (0.0, 0.0, 1.0), (-1.57, 1.57), 30.0),
    (),
  ),
  BodyFigure(
    "Hip_Pitch_Left",
    "Waist",
    (0.0, 0.106, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (0.000534, -0.007296, -0.018083),
    (0.975141, 0.2211, 0.0145808, 0.0017406),
    1.021,
    (0.00180547, 0.00145926, 0.00125327),
    JointFigure("Left_Hip_Pitch", (0.0, 1.0, 0.0), (-1.8, 1.57), 45.0),
    (),
  ),
  BodyFigure(
    "Hip_Roll_Left",
    "Hip_Pitch_Left",
    (0.0, 0.0, -0.02),
    (1.0, 0.0, 0.0, 0.0),
    (0.001101, 2.4e-05, -0.05375),
    (0.707081, -0.00599604, -0.00599604, 0.707081),
    0.385,
    (0.001743, 0.00151729, 0.000514712),
    JointFigure("Left_Hip_Roll", (1.0, 0.0, 0.0), (-0.2, 1.57), 30.0),
    (),
  ),
  BodyFigure(
    "Hip_Yaw_Left",
    "Hip_Roll_Left",
    (0.0, 0.0, -0.081854),
    (1.0, 0.0, 0.0, 0.0),
    (-0.007233, 0.000206, -0.089184),
    (0.696808, -0.033953, -0.0315708, 0.715758),
    2.166,
    (0.0257334, 0.0253024, 0.00259215),
    JointFigure("Left_Hip_Yaw", (0.0, 0.0, 1.0), (-1.0, 1.0), 30.0),
    (GeomFigure("cylinder", (0.05, 0.08), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),),
  ),
  BodyFigure(
    "Shank_Left",
    "Hip_Yaw_Left",
    (-0.014, 0.0, -0.134),
    (1.0, 0.0, 0.0, 0.0),
    (-0.006012, 0.000259, -0.124318),
    (0.997573, 0.00144024, -0.023949, 0.0653706),
    1.73,
    (0.0346951, 0.0345375, 0.00185844),
    JointFigure("Left_Knee_Pitch", (0.0, 1.0, 0.0), (0.0, 2.34), 60.0),
    (GeomFigure("cylinder", (0.05, 0.075), (0.0, 0.0, -0.12), (1.0, 0.0, 0.0, 0.0)),),
  ),
  BodyFigure(
    "Ankle_Cross_Left",
    "Shank_Left",
    (0.0, 0.0, -0.28),
    (1.0, 0.0, 0.0, 0.0),
    (-0.003722, 0.0, -0.007981),
    (0.443136, 0.551027, 0.551027, 0.443136),
    0.073,
    (2.9e-05, 2.56589e-05, 1.13411e-05),
    JointFigure("Left_Ankle_Pitch", (0.0, 1.0, 0.0), (-0.87, 0.35), 20.0),
    (),
  ),
  BodyFigure(
    "left_foot_link",
    "Ankle_Cross_Left",
    (0.0, 0.00025, -0.012),
    (1.0, 0.0, 0.0, 0.0),
    (-0.000249, 0.0, -0.00914),
    (0.0, 0.620755, 0.0, 0.784005),
    0.685,
    (0.00269786, 0.002385, 0.00218714),
    JointFigure("Left_Ankle_Roll", (1.0, 0.0, 0.0), (-0.44, 0.44), 15.0),
    (
      GeomFigure(
        "box", (0.1115, 0.05, 0.015), (0.01, 0.0, -0.015), (1.0, 0.0, 0.0, 0.0)
      ),
    ),
  ),
  BodyFigure(
    "Hip_Pitch_Right",
    "Waist",
    (0.0, -0.106, 0.0),
    (1.0, 0.0, 0.0, 0.0),
    (0.000534, 0.007514, -0.018082),
    (0.973446, -0.228403, 0.0147148, -0.00419349),
    1.021,
    (0.00180552, 0.0014632, 0.00124928),
    JointFigure("Right_Hip_Pitch", (0.0, 1.0, 0.0), (-1.8, 1.57), 45.0),
    (),
  ),
  BodyFigure(
    "Hip_Roll_Right",
    "Hip_Pitch_Right",
    (0.0, 0.0, -0.02),
    (1.0, 0.0, 0.0, 0.0),
    (0.001099, 2.4e-05, -0.053748),
    (0.707081, -0.00599604, -0.00599604, 0.707081),
    0.385,
    (0.001743, 0.00151729, 0.000514712),
    JointFigure("Right_Hip_Roll", (1.0, 0.0, 0.0), (-1.57, 0.2), 30.0),
    (),
  ),
  BodyFigure(
    "Hip_Yaw_Right",
    "Hip_Roll_Right",
    (0.0, 0.0, -0.081854),
    (1.0, 0.0, 0.0, 0.0),
    (-0.007191, -0.000149, -0.08922),
    (0.714468, -0.0315638, -0.0336391, 0.698146),
    2.17,
    (0.0257623, 0.0253298, 0.00259389),
    JointFigure("Right_Hip_Yaw", (0.0, 0.0, 1.0), (-1.0, 1.0), 30.0),
    (GeomFigure("cylinder", (0.05, 0.08), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),),
  ),
  BodyFigure(
    "Shank_Right",
    "Hip_Yaw_Right",
    (-0.014, 0.0, -0.134),
    (1.0, 0.0, 0.0, 0.0),
    (-0.005741, -0.000541, -0.122602),
    (0.99926, -0.000580963, -0.023461, -0.0304754),
    1.79,
    (0.0351717, 0.0349574, 0.00196589),
    JointFigure("Right_Knee_Pitch", (0.0, 1.0, 0.0), (0.0, 2.34), 60.0),
    (GeomFigure("cylinder", (0.05, 0.075), (0.0, 0.0, -0.12), (1.0, 0.0, 0.0, 0.0)),),
  ),
  BodyFigure(
    "Ankle_Cross_Right",
    "Shank_Right",
    (0.0, 0.0, -0.28),
    (1.0, 0.0, 0.0, 0.0),
    (-0.003722, 0.0, -0.007981),
    (0.443136, 0.551027, 0.551027, 0.443136),
    0.073,
    (2.9e-05, 2.56589e-05, 1.13411e-05),
    JointFigure("Right_Ankle_Pitch", (0.0, 1.0, 0.0), (-0.87, 0.35), 20.0),
    (),
  ),
  BodyFigure(
    "right_foot_link",
    "Ankle_Cross_Right",
    (0.0, -0.00025, -0.012),
    (1.0, 0.0, 0.0, 0.0),
    (-0.000248, 0.0, -0.00914),
    (0.0, 0.620755, 0.0, 0.784005),
    0.685,
    (0.00269786, 0.002385, 0.00218714),
    JointFigure("Right_Ankle_Roll", (1.0, 0.0, 0.0), (-0.44, 0.44), 15.0),
    (
      GeomFigure(
        "box", (0.1115, 0.05, 0.015), (0.01, 0.0, -0.015), (1.0, 0.0, 0.0, 0.0)
      ),
    ),
  ),
)


HOME_ROOT_HEIGHT = 0.665
"""Trunk height of the home keyframe, in metres."""
HOME_JOINT_POS: dict[str, float] = {
  "AAHead_yaw": 0.0,
  "Head_pitch": 0.0,
  "Left_Shoulder_Pitch": 0.0,
  "Left_Shoulder_Roll": -1.4,
  "Left_Elbow_Pitch": 0.0,
  "Left_Elbow_Yaw": -0.4,
  "Right_Shoulder_Pitch": 0.0,
  "Right_Shoulder_Roll": 1.4,
  "Right_Elbow_Pitch": 0.0,
  "Right_Elbow_Yaw": 0.4,
  "Waist": 0.0,
  "Left_Hip_Pitch": -0.2,
  "Left_Hip_Roll": 0.0,
  "Left_Hip_Yaw": 0.0,
  "Left_Knee_Pitch": 0.4,
  "Left_Ankle_Pitch": -0.2,
  "Left_Ankle_Roll": 0.0,
  "Right_Hip_Pitch": -0.2,
  "Right_Hip_Roll": 0.0,
  "Right_Hip_Yaw": 0.0,
  "Right_Knee_Pitch": 0.4,
  "Right_Ankle_Pitch": -0.2,
  "Right_Ankle_Roll": 0.0,
}
JOINT_FRICTIONLOSS = 0.1
JOINT_ARMATURE = 0.005
"""Reflected rotor inertia per joint in kg m^2 (the reference default class)."""
