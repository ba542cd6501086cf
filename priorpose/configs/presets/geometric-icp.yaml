# The geometric baseline followed by Open3D ICP refinement. The geometric backend gives no
# instance shape (no extras["model_points"]), so the refiner's defaults (rotation: auto,
# with_scale: auto) refine the translation only against the category prior; see docs/refinement.md.
backend: geometric
priors: default
segmenter: tabletop
refine: {name: icp}
