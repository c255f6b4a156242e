"""sinsd — a strapdown inertial navigation daemon with a 28-state joint navigation/sensor filter.

Conventions used throughout the package, in brief (the full statement, with the matrices
written out, is docs/conventions.md):

* Units: SI inside (m, s, rad, m/s², rad/s). Degrees and milliseconds appear only at the
  edges (config, payloads) and say so in their names (``lat_deg``, ``euler_deg``,
  ``step_ms``); drivers convert LSB, mg and °/s to SI.
* Navigation frame ``n``: local NED tangent plane whose origin is the initialisation fix.
  Body frame ``b``: FRD. A vector ``v`` expressed in frame ``a`` is written ``v_a``.
* Quaternion ``Q = [q0, q1, q2, q3]``: Hamilton, scalar first, rotating body → nav:
  ``v_n = C(Q) v_b``; ``Q̇ = ½ Ω(ω) Q`` with ω the body rate relative to nav, body axes.
* Specific force ``a`` = kinematic acceleration − gravity, body axes; at rest and level
  ``a = [0, 0, −g]``. Gravity in nav axes is ``g_n = [0, 0, +γ]`` (WGS-84 normal gravity);
  Earth rate ``ω_ie^n = ω_E [cos φ, 0, −sin φ]``.
* Arrays: states are ``(..., 28)``; a leading batch axis carries one mean, sigma points or
  particles through the same code. Covariances are ``(28, 28)``.
* Time: epochs and payload times are sensor time (s); compute times use the host's
  monotonic clock.
* Randomness: every draw comes from an injected ``numpy.random.Generator``.
"""

__version__ = "0.1.0"
