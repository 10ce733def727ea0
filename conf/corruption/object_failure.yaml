# LiDAR object failure (Yu et al.; Robo3D's incomplete echo): every point in a labelled box removed, per object, with p = 0.2 / 0.4 / 0.6
#   python -m fusionlab corruption=object_failure corruption.severity=1|2|3
name: object_failure_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  object_failure:
    fn: fusionlab.corrupt.lidar.object_failure
    ladder: {p: [0.2, 0.4, 0.6]}   # severity 1, 2, 3
    params: {}
# what the reports show
label: 'Object failure ${.severity}'
tex: 'Object failure ${.severity}'
tick: 'S${.severity}'
family: object_failure
family_title: 'LiDAR object failure'  # the family's figure panel title
family_tex: 'Object failure'  # its LaTeX column group
family_order: 22  # column group order: the suite's families after the paper's
clean_tick: 'clean'
