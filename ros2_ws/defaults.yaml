# colcon defaults for this workspace. colcon reads it when COLCON_DEFAULTS_FILE points here
# (the Makefile does that; by hand: `COLCON_DEFAULTS_FILE=$PWD/defaults.yaml colcon build`).
# Paths are relative to the directory colcon runs in, which must be ros2_ws/.
build:
  base-paths: ['../src']
  symlink-install: true
test:
  base-paths: ['../src']
list:
  base-paths: ['../src']
