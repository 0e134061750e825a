"""The scenario catalogue: small classes, one per type, named after their CARLA Leaderboard 2.0
counterparts, each placing its actors relative to a trigger point on the route."""

from datagen.scenarios.base import Scenario, ScenarioSpec
from datagen.scenarios.ego import ControlLoss
from datagen.scenarios.flows import (
    EnterActorFlow,
    HighwayExit,
    InterurbanActorFlow,
    InterurbanAdvancedActorFlow,
    MergerIntoSlowTraffic,
)
from datagen.scenarios.invading import InvadingTurn
from datagen.scenarios.junctions import (
    CrossingBicycleFlow,
    NonSignalizedJunction,
    NonSignalizedJunctionLeftTurn,
    NonSignalizedJunctionRightTurn,
    OppositeVehicleTakingPriority,
    PriorityAtJunction,
    SignalizedJunctionLeftTurn,
    SignalizedJunctionRightTurn,
    SignalizedJunctionStraight,
    StopSign,
)
from datagen.scenarios.obstacles import (
    Accident,
    AccidentTwoWays,
    ConstructionObstacle,
    ConstructionObstacleTwoWays,
    ParkedObstacle,
    ParkedObstacleTwoWays,
    VehicleOpensDoor,
    VehicleOpensDoorTwoWays,
)
from datagen.scenarios.parked import ParkingCrossingPedestrian, ParkingCutIn, StaticCutIn
from datagen.scenarios.sidelane import HazardAtSideLane, HazardAtSideLaneTwoWays
from datagen.scenarios.turns import BlockedIntersection, VehicleTurningRoute, VehicleTurningRoutePedestrian
from datagen.scenarios.vehicles import (
    HardBrake,
    HighwayCutIn,
    HighwayMerge,
    ParkingExit,
    YieldToEmergencyVehicle,
)
from datagen.scenarios.walkers import DynamicObjectCrossing, PedestrianCrossing

SCENARIOS: dict[str, type[Scenario]] = {
    cls.name: cls
    for cls in (
        SignalizedJunctionStraight,
        SignalizedJunctionLeftTurn,
        NonSignalizedJunction,
        OppositeVehicleTakingPriority,
        StopSign,
        PedestrianCrossing,
        DynamicObjectCrossing,
        ParkedObstacle,
        Accident,
        ConstructionObstacle,
        VehicleOpensDoor,
        HardBrake,
        ParkingExit,
        HighwayMerge,
        HighwayCutIn,
        YieldToEmergencyVehicle,
        EnterActorFlow,
        MergerIntoSlowTraffic,
        InterurbanActorFlow,
        SignalizedJunctionRightTurn,
        NonSignalizedJunctionLeftTurn,
        NonSignalizedJunctionRightTurn,
        PriorityAtJunction,
        BlockedIntersection,
        VehicleTurningRoute,
        VehicleTurningRoutePedestrian,
        CrossingBicycleFlow,
        ParkedObstacleTwoWays,
        AccidentTwoWays,
        ConstructionObstacleTwoWays,
        VehicleOpensDoorTwoWays,
        ParkingCutIn,
        StaticCutIn,
        ParkingCrossingPedestrian,
        ControlLoss,
        HazardAtSideLane,
        HazardAtSideLaneTwoWays,
        InvadingTurn,
        InterurbanAdvancedActorFlow,
        HighwayExit,
    )
}

# The 16 types the demo and the driving benches (bench/driving.py) train and evaluate on: their
# figures stay comparable across commits as the catalogue grows (`--scenarios core`).
CORE_SCENARIOS: tuple[str, ...] = tuple(SCENARIOS)[:16]

__all__ = ["CORE_SCENARIOS", "SCENARIOS", "Scenario", "ScenarioSpec"]
