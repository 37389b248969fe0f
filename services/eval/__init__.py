"""Floor-plan and layout metrics.

- ``floorplan``: the standard room / corner / angle metric (MonteFloor, HEAT, RoomFormer) and mean IoU.
- ``segmentation``: Bormann et al. room-segmentation recall and precision.
- ``masks``: polygon rasterisation, label maps and segmentation PNGs.
- ``inputs``: reading GeoJSON plans and Structured3D pixel files, folders of scenes.
"""
