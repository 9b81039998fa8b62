# Triplet sampling defaults (factory.triplets.TripletConfig). Units: pixels of the rendered
# image for sizes and disparities, normalized scene units for baselines and jitter.
#
# Render size = the buffer's sample size; nothing is rendered that the learner crops away.
height: 256
width: 320
# Pose sources: the training viewpoints (the paper), jittered ones, and poses interpolated
# towards a neighbouring training view (slerp + lerp). Relative weights.
poses:
  train: 0.5
  jitter: 0.25
  interpolate: 0.25
jitter_rotation_deg: 3.0
jitter_translation: 0.03
interpolate_neighbours: 2
# "disparity": the median disparity of each triplet is drawn uniform in disparity_range (pixels
# at the rendered 320x256), whatever the scene's scale, so the medians cover [2, 60] px and the
# per-pixel disparities spread around them. Disparity scales with the render width: for a
# 512-wide render, [4, 120] gives the same geometry. "paper": b drawn from baselines (scene units).
baseline_mode: disparity
disparity_range: [2.0, 60.0]
baselines: [0.5, 0.3, 0.1]
# In disparity mode the baseline is then capped so that each side camera stays within 2 camera
# spacings (the median distance between neighbouring training cameras) of a training camera:
# views a NeRF renders beyond where the photos were taken are guesses. 0: no cap.
max_reach: 2.0
# 3: one triplet per sampled pose (the paper's; `nsf scene render` at training viewpoints). An odd
# N > 3 renders a row of N collinear views, b apart along the pose's x axis, and cuts it into up
# to N - 2 triplets of baselines b, 2b, ..., each centred on a different view, each spacing kept
# only where the disparity rule above and max_reach allow it, each gated on its own: 9 gives about
# twice the accepted triplets per CPU-second on the real captures (configs/job-real.yaml uses it;
# benchmarks/README.md, "Triplet rows").
row_views: 3
# Scale augmentation as a focal change: the frame is scaled by s_min * U(1.0, 1.25), s_min being
# the scale at which it just covers 320x256; a random 320x256 window (principal-point shift).
focal_scale: [1.0, 1.25]
random_crop: true
# Quality gate: keep a triplet when all values are finite and >= 50% of the center pixels
# have AO >= 0.5 (the NS loss's confidence threshold). max_warp_ratio R > 0 also asks that on
# those pixels the better of the two side views warped by the rendered disparity leaves at most
# R of the error of the better unwarped one (factory/triplets/gates.py; off here, as in the paper).
ao_threshold: 0.5
min_ao_fraction: 0.5
max_warp_ratio: 0.0
max_attempts: 20
# The label confidence each record stores (the NS loss's weight of its label). 0: the center
# view's AO, as in the paper. s > 0 (pixels): AO * exp(-(spread / s)^2), spread = b * fx times the
# spread of 1/z over the ray's weights, so a label the NeRF spreads over fog, floaters or several
# layers weighs less (factory/triplets/sampling.py label_confidence; benchmarks/README.md, "Label
# confidence from the depth spread").
spread_scale: 0.0
