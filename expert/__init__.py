"""The rule-based expert driver (a PDM-Lite analogue). Knows nothing about any simulator: it reads a
`expert.world.WorldView` and returns `expert.world.Control`."""
