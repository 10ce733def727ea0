# LiDAR crosstalk (Dong et al.): 0.4 / 1.2 / 2 % of the points get range noise sigma = 3 m
#   python -m fusionlab corruption=crosstalk corruption.severity=1|2|3
name: crosstalk_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  crosstalk:
    fn: fusionlab.corrupt.lidar.crosstalk
    ladder: {fraction: [0.004, 0.012, 0.02]}   # severity 1, 2, 3
    params: {sigma: 3.0}
# what the reports show
label: 'Crosstalk ${.severity}'
tex: 'Crosstalk ${.severity}'
tick: 'S${.severity}'
family: crosstalk
family_title: 'LiDAR crosstalk'  # the family's figure panel title
family_tex: 'Crosstalk'  # its LaTeX column group
family_order: 20  # column group order: the suite's families after the paper's
clean_tick: 'clean'
