"""Static constants of the Cleaner world (docs/cleaner.md): sizes that fix array shapes."""

# World: a 15 x 15 floor centred on the origin, walls 1 unit thick just outside it.
FLOOR_HALF = 7.5
WALL_THICKNESS = 1.0
NUM_WALLS = 4

# Maximum counts fix array shapes; the drawn counts are in EnvParams.
MAX_OBSTACLES = 5
MAX_CHARGERS = 3
NUM_SOLIDS = NUM_WALLS + MAX_OBSTACLES  # walls first, then obstacles
NUM_DIRT = 20

# Agent and objects.
AGENT_RADIUS = 0.5
DIRT_RADIUS = 0.3
CONTACT_SKIN = 0.01  # contact while centre-to-rectangle distance <= radius + skin
REST_DISTANCE = 0.505  # the agent comes to rest with its centre this far from a face

# Actions: 0 turns clockwise (right on the y-up map), 1 keeps the heading, 2 turns left.
NUM_ACTIONS = 3
NUM_OBJECTIVES = 3
OBJECTIVE_NAMES = ("collision_avoidance", "cleaning", "recharging")
OBJECTIVE_SHORT = ("ca", "fc", "rg")

# Observation: egocentric 50 x 50 x 1 grayscale camera, 10 pixels per world unit.
OBS_SIZE = 50
PIXELS_PER_UNIT = 10.0

# Gray levels (0.299 R + 0.587 G + 0.114 B of the RGB colour, rounded).
GRAY_FLOOR = 255
GRAY_SOLID = 0
GRAY_CHARGER = 128
GRAY_MARKER = 150
MARKER_RADIUS = 1.0 / 12.0
MARKER_AHEAD = 0.25
DIRT_RING_RADII = (0.3, 0.2, 0.12)  # black, white, black discs
