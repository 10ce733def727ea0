# LiDAR points reducing (MultiCorrupt): drop 70 / 80 / 90 % of every sweep's points
#   python -m fusionlab corruption=points_reducing corruption.severity=1|2|3
name: points_reducing_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  points_reducing:
    fn: fusionlab.corrupt.lidar.points_reducing
    ladder: {drop: [0.7, 0.8, 0.9]}   # severity 1, 2, 3
    params: {}
# what the reports show
label: 'Points ${.severity}'
tex: 'Points ${.severity}'
tick: 'S${.severity}'
family: points_reducing
family_title: 'LiDAR points reducing'  # the family's figure panel title
family_tex: 'Points reducing'  # its LaTeX column group
family_order: 11  # column group order: the suite's families after the paper's
clean_tick: 'clean'
