"""seafloor: readers and writers of every file format (docs/formats.md). Nothing heavy is imported here.

    acfr_raw     ACFR *.RAW.auv navigation logs (RDI, PAROSCI, PHINS_COMPASS, 3DM, SSBL_FIX, VIS, GPS_FIX)
    acfr_calib   ACFR .calib stereo calibration (55/57/100 numbers)
    opencv_yaml  OpenCV FileStorage stereo calibration (oplab left/right/extrinsics, or M1 D1 M2 D2 R T)
    acfr_images  PR_YYYYMMDD_HHMMSS_mmm_LC16.tif names, left/right pairing by time
    acfr_pose    stereo_pose_est.data (V1, V2) and vehicle_pose_est.data
    native       seafloor's CSV navigation format (docs/native-format.md)
    load         load_nav / load_calibration: a dive as its dive.yaml describes it
    calib_checks the numeric checks both calibration readers apply (finite, K, principal point, R, baseline, size)
    textio       strict UTF-8 text and YAML with errors naming file:line; strtod-like number parsing
    constraints  the loop-closure constraints CSV
    ply          PLY meshes: seafloor's binary layout (written, read by numpy), any other PLY through trimesh
    geotiff      GeoTIFF rasters: small ones in one go, large maps window by window into a COG; readers
    mesh_files   georeferenced OBJ/MTL and GLB exports of the textured model, their CRS sidecars
    tiles3d      3D Tiles: GLB tiles and tileset.json
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
