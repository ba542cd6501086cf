# The geometric baseline followed by Open3D ICP refinement.
backend: geometric
priors: default
segmenter: tabletop
refine: {method: icp}
