# Spatial misalignment (MultiCorrupt): each camera, with p = 0.2 / 0.4 / 0.6, rotated U(-b, b)^3 deg, b = 1 / 2 / 3
#   python -m fusionlab corruption=spatial_misalignment corruption.severity=1|2|3
name: spatial_misalignment_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  spatial_misalignment:
    fn: fusionlab.corrupt.misalignment.spatial_misalignment
    ladder: {rot: [1.0, 2.0, 3.0], p: [0.2, 0.4, 0.6]}   # severity 1, 2, 3
    params: {trans: 0.0, space: metric}
# what the reports show
label: 'Spatial misalignment ${.severity}'
tex: 'Spatial misalignment ${.severity}'
tick: 'S${.severity}'
family: spatial_misalignment
family_title: 'Spatial misalignment'  # the family's figure panel title
family_tex: 'Spatial'  # its LaTeX column group
family_order: 19  # column group order: the suite's families after the paper's
clean_tick: 'clean'
