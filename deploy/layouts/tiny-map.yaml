# Tiny example map_server map (10 m x 7.5 m at 25 cm, ASCII PGM) for planner-proc tests:
# a wall rises from the bottom edge at map x = -0.5..0.5; the top-left corner is unknown.
image: tiny-map.pgm
resolution: 0.25
origin: [-5.0, -2.0, 0.0]
occupied_thresh: 0.65
free_thresh: 0.196
negate: 0
mode: trinary
