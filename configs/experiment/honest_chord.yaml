# @package _global_
# Measured points carry chord-length s (as from a real polyline) but the rod length is known; the design
# fits one scale on s (notes, fact 4). python scripts/train.py +experiment=honest_chord
arc_length: chord-known-length
placement: scale
