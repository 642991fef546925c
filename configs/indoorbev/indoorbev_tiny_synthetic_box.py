# The box twin of the tiny IndoorBEV config (issue 26): footprints are the rotated boxes (the seed's real
# labels), for training and scoring; everything else as indoorbev_tiny_synthetic.py.
_base_ = ['./indoorbev_tiny_synthetic.py']

footprint = 'box'
