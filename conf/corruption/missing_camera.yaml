# Missing camera (MultiCorrupt): each view blacked out with p = 0.2 / 0.4 / 0.6
#   python -m fusionlab corruption=missing_camera corruption.severity=1|2|3
name: missing_camera_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  missing_camera:
    fn: fusionlab.corrupt.camera.missing_camera
    ladder: {p: [0.2, 0.4, 0.6]}   # severity 1, 2, 3
    params: {}
# what the reports show
label: 'Missing camera ${.severity}'
tex: 'Missing camera ${.severity}'
tick: 'S${.severity}'
family: missing_camera
family_title: 'Missing camera'  # the family's figure panel title
family_tex: 'Missing camera'  # its LaTeX column group
family_order: 17  # column group order: the suite's families after the paper's
clean_tick: 'clean'
