# @package _global_
# A photo or scan of one dark stroke on light paper (rodnet.targets.trace_image): denoise, threshold,
# clean-up, skeleton, longest path, ends rebuilt (a flat face, or a round cap's centre), resampled.
# px_to_m: metres per pixel. Given, the target is in metres (pixels * px_to_m) whatever units says; null
#   with units: unit scales the curve to unit length; null with units: physical is refused. auto: metres
#   per pixel from the printed marker in view (marker below; pip install 'rodnet[photo]', OpenCV), whose
#   homography also undoes the camera's tilt: the marker must lie in the rod's plane.
# marker: kind checkerboard | aruco (DICT_4X4_50); size_mm: a square's side, or the ArUco marker's;
#   pattern: the checkerboard's inner corners [columns, rows]. Read only with px_to_m: auto.
# clamp: null takes the end in the clamp's fixture when one is in view, else the top-most (then left-most)
#   end; or give a pixel [row, col] near it. Other dark objects in view (a ruler, a stand) are ignored and
#   named in meta["trace"]["objects_ignored"]: the rod is the one at clamp, else the one leaving a fixture.
# method: flatten (divide by the paper background, then Otsu: uneven light, phone photos), sauvola (local
#   threshold) or otsu (one global level: flat scans); threshold: a fixed grey level in (0, 1) instead.
# background_px: window of the paper background / local threshold (null: a tenth of the shorter side, >= 31
#   px; it must exceed ~3 stroke widths). denoise_px, smooth_px: Gaussians before the threshold and along
#   the path. min_area_fraction: dark blobs under this fraction of the stroke's area are specks, ignored.
# The tracing is reported in the target's meta["trace"] (traced length, stroke width, threshold used).
# path: one image, or a glob, a directory or a list of them, designed in one batch as for target=file.
defaults:
  - override /noise: none  # real data carries its own noise
target:
  kind: image
  path: ???
  shard: null  # i/N: job i (0 <= i < N) takes the i-th of N slices of the sorted files (a multirun)
  px_to_m: null
  marker:
    kind: null
    size_mm: null
    pattern: null
  clamp: null
  n_points: 101
  method: flatten
  threshold: null
  background_px: null
  denoise_px: 1.0
  smooth_px: 2.5
  min_area_fraction: 0.05
  ends: auto  # the free ends: flat (a rod cut square), round (a pen's cap) or auto (told apart, from ~8 px wide)
  units: unit
  theta0: null
  sigma: null
