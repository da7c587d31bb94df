# @package _global_
# Measured points carry chord-length s (as from a real polyline) but the rod length is known; the design
# places every point at its nearest point of the rod (docs/physics.md §5). python scripts/train.py +experiment=honest_chord
arc_length: chord-known-length
placement: project
