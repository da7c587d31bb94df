# @package _global_
# A rod hanging under its own weight alone (the default).
effects:
  - {name: gravity}
