"""simvis: occlusion-aware perception for driving simulation."""
