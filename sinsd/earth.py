"""Earth model: WGS-84 normal gravity, Earth rate, and NED <-> geodetic (pure functions)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_GM = 3.986004418e14  # m^3/s^2
OMEGA_E = 7.292115e-5  # Earth rotation rate, rad/s (docs/conventions.md)
GAMMA_E = 9.7803253359  # normal gravity at the equator, m/s^2
SOMIGLIANA_K = 0.00193185265241  # Somigliana constant


class Origin(NamedTuple):
    """A geodetic point: latitude and longitude in degrees, ellipsoidal height in m."""

    lat_deg: float
    lon_deg: float
    alt_m: float


# The default origin of the NED frame and initial fix: Tomsk, where the paper's authors work.
# The configuration's ``[gnss.config]``, the models, the simulator and the study default to it.
DEFAULT_ORIGIN = Origin(lat_deg=56.47, lon_deg=84.95, alt_m=150.0)

_M = OMEGA_E**2 * WGS84_A**2 * WGS84_A * (1 - WGS84_F) / WGS84_GM  # ω²a²b/GM


def normal_gravity(lat_rad: float, h_m: ArrayLike = 0.0) -> NDArray[np.float64]:
    """WGS-84 normal gravity γ(φ, h) in m/s² (Somigliana with the free-air height term).

    γ0(φ) = γe (1 + k sin²φ) / sqrt(1 − e² sin²φ)
    γ(φ, h) = γ0 [1 − 2/a (1 + f + m − 2 f sin²φ) h + 3 h²/a²]     (NIMA TR8350.2 eq. 4-3)
    """
    s2 = np.sin(lat_rad) ** 2
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    h = np.asarray(h_m, dtype=float)
    return g0 * (1.0 - 2.0 / WGS84_A * (1.0 + WGS84_F + _M - 2.0 * WGS84_F * s2) * h
                 + 3.0 * h**2 / WGS84_A**2)


def normal_gravity_dh(lat_rad: float, h_m: ArrayLike = 0.0) -> NDArray[np.float64]:
    """∂γ/∂h in 1/s² (derivative of :func:`normal_gravity` with respect to height)."""
    s2 = np.sin(lat_rad) ** 2
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    h = np.asarray(h_m, dtype=float)
    return g0 * (-2.0 / WGS84_A * (1.0 + WGS84_F + _M - 2.0 * WGS84_F * s2) + 6.0 * h / WGS84_A**2)


def earth_rate_ned(lat_rad: float) -> NDArray[np.float64]:
    """Earth rate in NED at latitude φ, rad/s: ω_ie^n = ω_E [cos φ, 0, −sin φ]."""
    return OMEGA_E * np.array([np.cos(lat_rad), 0.0, -np.sin(lat_rad)])


def geodetic_to_ecef(lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike) -> NDArray:
    """Geodetic (φ, λ, h) to ECEF, m. Returns ``(..., 3)``."""
    lat, lon, h = (np.asarray(v, dtype=float) for v in (lat_rad, lon_rad, h_m))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon),
                     (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - WGS84_E2) + h) * np.sin(lat)], axis=-1)


def ecef_to_geodetic(xyz: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """ECEF (m) to geodetic (φ rad, λ rad, h m), Bowring's method with two iterations."""
    p_ = np.asarray(xyz, dtype=float)
    x, y, z = p_[..., 0], p_[..., 1], p_[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(4):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - n
    return lat, lon, h


def _c_en(lat: float, lon: float) -> NDArray:
    """Rotation ECEF → NED at (φ, λ)."""
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def ned_to_geodetic(r_ned: ArrayLike, lat0_rad: float, lon0_rad: float, h0_m: float
                    ) -> tuple[NDArray, NDArray, NDArray]:
    """NED offset (m) from the origin (φ0, λ0, h0) to geodetic (φ rad, λ rad, h m)."""
    e0 = geodetic_to_ecef(lat0_rad, lon0_rad, h0_m)
    ecef = e0 + np.asarray(r_ned, dtype=float) @ _c_en(lat0_rad, lon0_rad)
    return ecef_to_geodetic(ecef)


def geodetic_to_ned(lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike,
                    lat0_rad: float, lon0_rad: float, h0_m: float) -> NDArray:
    """Geodetic (φ, λ, h) to NED offset from the origin (φ0, λ0, h0), m."""
    d = geodetic_to_ecef(lat_rad, lon_rad, h_m) - geodetic_to_ecef(lat0_rad, lon0_rad, h0_m)
    return d @ _c_en(lat0_rad, lon0_rad).T
