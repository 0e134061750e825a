"""Weather and time of day for the synthetic camera: six named presets, one frozen record each.

A route stores only the weather's name (the route files import `WEATHERS` from here), and the
renderer turns the name back into numbers with `Weather.preset`. Everything a preset changes is a
cheap colour transform: the sky gradient, the light that shades faces, a tint, fog that pulls
colours towards the fog colour with distance, and at night headlights and lit lamps. None of it
needs a per-pixel pass except the ground under fog or headlights, which is one precomputed
multiply-add per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

WEATHERS: tuple[str, ...] = ("clear", "cloudy", "sunset", "rain", "fog", "night")

BGR = tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class Weather:
    """How a frame looks. Colours are BGR (OpenCV's order); factors multiply colours.

    - `sky_top` / `sky_horizon`: the sky gradient from the top of the image to the horizon.
    - `ambient` and `sun`: every face is lit by `ambient + sun_strength * max(0, normal . sun)`,
      so walls facing the sun are brighter than the others and roofs brightest at noon.
    - `tint`: multiplies every lit colour (warm at sunset, cold and dim at night).
    - `fog_distance`: metres at which a colour is 95 % fog (contrast falls as exp(-3 d / D));
      None for none. `fog_colour` is what far things fade into.
    - `night`: headlights light a cone ahead, lamps (signals, tail and head lights, windows) glow.
    - `rain`: streak density (0 none, 1 heavy); `wet` darkens and glosses the road.
    """

    name: str
    sky_top: BGR
    sky_horizon: BGR
    ground: BGR
    ambient: float
    sun: tuple[float, float, float]  # direction towards the sun in the world frame (x east, y north, z up)
    sun_strength: float
    tint: tuple[float, float, float]
    fog_distance: float | None = None
    fog_colour: BGR = (200, 200, 200)
    night: bool = False
    rain: float = 0.0
    wet: bool = False

    @staticmethod
    def preset(name: str) -> Weather:
        """The named preset; ValueError (naming the weather and the known ones) for anything else."""
        try:
            return _PRESETS[name]
        except (KeyError, TypeError):
            raise ValueError(f"unknown weather {name!r}; known: {', '.join(WEATHERS)}") from None


_CLEAR = Weather(
    name="clear",
    sky_top=(200, 130, 60),
    sky_horizon=(235, 210, 180),
    ground=(70, 110, 90),
    ambient=0.62,
    sun=(0.45, 0.35, 0.82),
    sun_strength=0.45,
    tint=(1.0, 1.0, 1.0),
)
_PRESETS: dict[str, Weather] = {
    "clear": _CLEAR,
    "cloudy": replace(
        _CLEAR,
        name="cloudy",
        sky_top=(160, 150, 140),
        sky_horizon=(200, 198, 195),
        ground=(70, 100, 85),
        ambient=0.78,
        sun_strength=0.15,
        tint=(0.95, 0.93, 0.9),
        fog_distance=900.0,
        fog_colour=(190, 188, 185),
    ),
    "sunset": replace(
        _CLEAR,
        name="sunset",
        sky_top=(140, 80, 70),
        sky_horizon=(90, 150, 245),
        ground=(60, 90, 95),
        ambient=0.5,
        sun=(-0.95, 0.1, 0.3),
        sun_strength=0.55,
        tint=(0.78, 0.9, 1.12),
        fog_distance=700.0,
        fog_colour=(120, 160, 230),
    ),
    "rain": replace(
        _CLEAR,
        name="rain",
        sky_top=(110, 105, 100),
        sky_horizon=(150, 148, 145),
        ground=(55, 80, 65),
        ambient=0.62,
        sun_strength=0.1,
        tint=(0.85, 0.84, 0.82),
        fog_distance=260.0,
        fog_colour=(140, 138, 135),
        rain=0.8,
        wet=True,
    ),
    "fog": replace(
        _CLEAR,
        name="fog",
        sky_top=(192, 192, 190),
        sky_horizon=(200, 200, 198),
        ground=(80, 100, 90),
        ambient=0.8,
        sun_strength=0.1,
        tint=(0.95, 0.95, 0.95),
        fog_distance=90.0,
        fog_colour=(198, 198, 196),
    ),
    "night": replace(
        _CLEAR,
        name="night",
        sky_top=(30, 14, 8),
        sky_horizon=(55, 35, 28),
        ground=(70, 100, 85),
        ambient=0.16,
        sun=(0.2, 0.3, 0.93),
        sun_strength=0.04,
        tint=(1.05, 0.95, 0.9),
        fog_distance=400.0,
        fog_colour=(30, 22, 18),
        night=True,
    ),
}
assert tuple(_PRESETS) == WEATHERS
