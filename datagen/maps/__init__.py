"""Maps: specs, the netgenerate/netconvert builder and its cache, and the neutral RoadMap reader."""

from datagen.maps.build import BuiltMap, build_map
from datagen.maps.spec import MapSpec

__all__ = ["BuiltMap", "MapSpec", "build_map"]
