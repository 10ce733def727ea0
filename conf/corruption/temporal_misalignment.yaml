# Temporal misalignment (MultiCorrupt): with p = 0.2 / 0.4 / 0.6 the LiDAR frame (keyframe and
# sweeps) and, independently, each camera come from the previous keyframe, 0.5 s earlier.
# Needs a reader with sequences (synthetic, nuScenes); KITTI refuses it.
#   python -m fusionlab corruption=temporal_misalignment corruption.severity=1|2|3
name: temporal_misalignment_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  temporal_misalignment:
    fn: fusionlab.corrupt.temporal.temporal_misalignment
    ladder: {p: [0.2, 0.4, 0.6]}   # severity 1, 2, 3
    params: {}
# what the reports show
label: 'Temporal misalignment ${.severity}'
tex: 'Temporal misalignment ${.severity}'
tick: 'S${.severity}'
family: temporal_misalignment
family_title: 'Temporal misalignment'  # the family's figure panel title
family_tex: 'Temporal'  # its LaTeX column group
family_order: 18  # column group order: the suite's families after the paper's
clean_tick: 'clean'
