# Motion blur (MultiCorrupt): camera line kernel sigma 6 / 10 / 13 px at 1600 px width; LiDAR jitter 0.06 / 0.10 / 0.13 m
#   python -m fusionlab corruption=motion_blur corruption.severity=1|2|3
name: motion_blur_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  motion_blur:
    fn: fusionlab.corrupt.camera.motion_blur
    ladder: {sigma: [6.0, 10.0, 13.0], jitter: [0.06, 0.10, 0.13]}   # severity 1, 2, 3
    params: {}
# what the reports show
label: 'Motion blur ${.severity}'
tex: 'Motion blur ${.severity}'
tick: 'S${.severity}'
family: motion_blur
family_title: 'Motion blur'  # the family's figure panel title
family_tex: 'Motion blur'  # its LaTeX column group
family_order: 14  # column group order: the suite's families after the paper's
clean_tick: 'clean'
