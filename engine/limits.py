"""The documented bounds of a run specification, defined once (``engine.spec`` applies them,
the README lists them, the service's settings default to the work budget below).

They keep every number of a run far from what double precision can represent (a 1e300 m cube
or process noise overflows, and a run must never "succeed" with non-finite metrics), and every
list small enough that one job cannot hold a worker or the database hostage. The work budget
bounds the product of the sizes; the list limits bound each size alone.
"""

from __future__ import annotations

import math

# Magnitudes.
MAX_DISTANCE_M = 1e5
"""Largest magnitude of any coordinate (cameras, obstacles, paths, truth, priors) and of any
length or per-frame standard deviation in metres (cube edge, circle radius, marker offsets,
camera range, process noise, prior std, random-walk step, layout jitter): 100 km."""
MAX_SPEED_M_S = 1e5
"""Largest speed-like std (``prior_velocity_std_m_s``), in m/s."""
MAX_ACCELERATION_M_S2 = 1e4
"""Largest acceleration std (``accel_noise_m_s2``), in m/s^2."""
MAX_ANGLE_RAD = 1e4
"""Largest magnitude of an angle (headings, rotations, start angles, recorded bearings), rad."""
FULL_TURN_RAD = 2 * math.pi
"""Largest field of view (a camera that sees all around)."""
MAX_BEARING_NOISE_STD_RAD = math.pi
"""Largest bearing noise std: beyond pi a bearing carries no information."""
MAX_ANGULAR_RATE_RAD_S = 1e4
"""Largest angular speed or angular-speed std (``rotation_rate_rad_s``,
``prior_angular_velocity_std_rad_s``), in rad/s."""
MAX_ANGULAR_ACCELERATION_RAD_S2 = 1e4
"""Largest angular acceleration std (``angular_accel_noise_rad_s2``), in rad/s^2."""
MIN_FRAME_PERIOD_S = 1e-6
"""Shortest frame period: 1 MHz."""
MAX_FRAME_PERIOD_S = 1.0
"""Longest frame period: 1 Hz (slower, the constant-velocity covariances span so many decades
that the Kalman updates lose positive definiteness)."""
MAX_TIME_CONSTANT_S = 1e4
"""Longest motion time constant (``velocity_time_constant_s``, the Ornstein-Uhlenbeck velocity's
reversion time; the shortest is ``MIN_FRAME_PERIOD_S``), in seconds: beyond, its process
covariance underflows towards a singular one."""
MAX_FACTOR = 1e4
"""Largest magnitude of a dimensionless parameter (revolutions, projection scale, bandwidth
scale, UKF beta and kappa)."""
MAX_RADIUS_MM = MAX_DISTANCE_M * 1000
"""Largest radius of a P(error <= r) metric, in mm."""
MAX_IMAGE_SIZE_PX = 100_000
"""Largest image width or height of a pinhole camera, in pixels; also the largest magnitude of a
pixel coordinate (principal point, recorded centroid)."""
MAX_FOCAL_PX = 1e6
"""Largest focal length of a pinhole camera, in pixels."""
MAX_PIXEL_NOISE_STD_PX = 1e3
"""Largest centroid noise std, in pixels."""
MAX_DISTORTION = 1e3
"""Largest magnitude of a Brown-Conrady distortion coefficient (k1, k2, p1, p2, k3)."""
COPLANAR_TOLERANCE = 1e-6
"""A polygon occluder's vertices are coplanar when none is farther from their best-fit plane
than this fraction of the polygon's largest vertex-to-vertex distance."""

# List sizes.
MIN_FRAMES = 2
"""Fewest frames T of a scene (generated, explicit or recorded)."""
MAX_FRAMES = 100_000
"""Most frames T of a scene."""
MAX_MARKERS = 1_000
"""Most markers M (body offsets, explicit positions, recordings, prior means)."""
MAX_CAMERAS = 256
"""Most cameras C."""
MAX_OBSTACLES = 1_000
"""Most segment obstacles K."""
MAX_OCCLUDERS = 1_000
"""Most 3D occluders (boxes and polygons) of a scene."""
MAX_POLYGON_VERTICES = 1_000
"""Most vertices of a polygon occluder."""
MAX_WAYPOINTS = 10_000
"""Most points of a waypoints motion."""
MAX_RADII = 32
"""Most radii of the P(error <= r) metrics (each adds two columns per marker)."""

# Work.
DEFAULT_MAX_WORK_UNITS = 5_000_000_000
"""Default budget of one run, in work units (``WORK_UNITS_FORMULA``)."""
WORK_UNITS_FORMULA = (
    "particles x markers x cameras x frames (likelihood; particles = 1 for a method that is "
    "no particle filter in the scene) + markers x cameras x obstacles x frames (occlusion, "
    "simulated scenes only)"
)
"""What one run's work units count."""
