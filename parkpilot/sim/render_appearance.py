"""Per-episode look of the rendered world: asphalt, paint, sky, sun and exposure, drawn from the
episode's "appearance" stream. Varying these between episodes keeps a model from memorising pixel values
(it has to learn shapes); drawing them from their own stream keeps occupancy and start poses unchanged.
Colours are BGR floats in 0-255; shading turns a base colour and a face normal into the painted colour.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BGR = tuple[float, float, float]


@dataclass(frozen=True)
class Appearance:
    exposure: float = 1.0                # global gain on everything lit
    lot_asphalt: BGR = (82.0, 84.0, 86.0)
    road_asphalt: BGR = (74.0, 75.0, 77.0)
    outside_ground: BGR = (70.0, 110.0, 95.0)     # verge beyond the roads (grass/dirt)
    slot_paint: BGR = (225.0, 228.0, 230.0)
    road_edge_paint: BGR = (225.0, 228.0, 230.0)
    centre_paint: BGR = (225.0, 228.0, 230.0)
    sky_zenith: BGR = (200.0, 150.0, 105.0)
    sky_horizon: BGR = (235.0, 220.0, 205.0)
    wall: BGR = (160.0, 162.0, 165.0)
    sun_azimuth: float = math.radians(220.0)      # world frame, counter-clockwise from x (east)
    sun_elevation: float = math.radians(45.0)
    ambient: float = 0.6                 # share of light that reaches faces turned away from the sun
    shadow: float = 0.55                 # ground brightness inside a cast shadow
    stains: int = 10                     # darker/lighter asphalt patches in the lot

    @property
    def sun(self) -> np.ndarray:
        """Unit vector towards the sun in the world frame."""
        ce = math.cos(self.sun_elevation)
        return np.array([ce * math.cos(self.sun_azimuth), ce * math.sin(self.sun_azimuth),
                         math.sin(self.sun_elevation)])

    def shade(self, color, normal=(0.0, 0.0, 1.0)) -> tuple[int, int, int]:
        """Lambert shading with ambient floor and exposure, as an int BGR tuple for cv2."""
        lit = max(0.0, float(np.dot(self.sun, normal)))
        k = self.exposure * (self.ambient + (1.0 - self.ambient) * lit)
        return tuple(int(round(min(255.0, max(0.0, c * k)))) for c in color)

    def flat(self, color) -> tuple[int, int, int]:
        """A colour on the (horizontal, unshadowed) ground."""
        return self.shade(color, (0.0, 0.0, 1.0))

    @staticmethod
    def sample(rng: np.random.Generator) -> "Appearance":
        def jitter(base, amount):
            return tuple(float(np.clip(b + rng.uniform(-amount, amount), 0, 255)) for b in base)

        grey = rng.uniform(55.0, 110.0)
        tint = rng.uniform(-3.0, 3.0, size=3)
        lot = tuple(float(grey + t) for t in tint)
        k = rng.uniform(0.85, 1.05)                 # roads: a little darker or lighter, same hue
        road = jitter(tuple(c * k for c in lot), 2.0)
        verge = [(70.0, 110.0, 95.0), (80.0, 125.0, 140.0), (95.0, 105.0, 110.0)][int(rng.integers(3))]
        paint_level = rng.uniform(185.0, 240.0)
        yellow = rng.uniform(0.0, 0.25)             # worn/yellowed paint: less blue
        paint = (paint_level * (1.0 - yellow), paint_level * (1.0 - 0.3 * yellow), paint_level)
        overcast = rng.uniform(0.0, 1.0)
        zenith = tuple(float(a * (1 - overcast) + b * overcast)
                       for a, b in zip((205.0, 150.0, 100.0), (200.0, 195.0, 190.0)))
        horizon = jitter((235.0, 222.0, 210.0), 10.0)
        return Appearance(
            exposure=float(rng.uniform(0.8, 1.15)),
            lot_asphalt=lot,
            road_asphalt=road,
            outside_ground=jitter(verge, 12.0),
            slot_paint=paint,
            road_edge_paint=jitter(paint, 8.0),
            centre_paint=jitter(paint, 8.0),
            sky_zenith=zenith,
            sky_horizon=horizon,
            wall=jitter((lambda g: (g, g + 2.0, g + 4.0))(rng.uniform(130.0, 185.0)), 5.0),
            sun_azimuth=float(rng.uniform(0.0, 2.0 * math.pi)),
            sun_elevation=math.radians(float(rng.uniform(25.0, 70.0))),
            ambient=float(rng.uniform(0.5 + 0.3 * overcast, 0.65 + 0.3 * overcast)),
            shadow=float(rng.uniform(0.45, 0.7) + 0.2 * overcast),
            stains=int(rng.integers(4, 20)),
        )
