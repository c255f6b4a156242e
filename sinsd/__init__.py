"""sinsd — a strapdown inertial navigation daemon with a 28-state joint navigation/sensor filter.

Conventions (used everywhere in the package; functions below stay short because of them):

* Units: SI inside (m, s, rad, m/s², rad/s). Degrees, mg and °/s appear only at the edges
  (drivers, config, payloads) and say so in their names (``lat_deg``, ``euler_deg``).
* Navigation frame ``n``: local NED tangent plane whose origin is the initialisation fix.
  Body frame ``b``: FRD. A vector ``v`` expressed in frame ``a`` is written ``v_a``.
* Quaternion ``Q = [q0, q1, q2, q3]``: Hamilton, scalar first, rotating body → nav:
  ``v_n = C(Q) v_b``. ``C(Q)`` and ``Ω(ω)`` are the matrices printed under eq. (1) of the
  source paper (Konakov et al., TUSUR).
* Specific force ``a`` = kinematic acceleration − gravity, body axes; at rest and level
  ``a = [0, 0, −g]``. Gravity in nav axes is ``g_n = [0, 0, +γ]``.
* Arrays: states are ``(..., 28)``; a leading batch axis carries one mean, sigma points or
  particles through the same code. Covariances are ``(28, 28)``.
* Randomness: every draw comes from an injected ``numpy.random.Generator``.
"""

__version__ = "0.1.0"
