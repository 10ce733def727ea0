# LiDAR beams reducing (MultiCorrupt): keep 16 / 8 / 4 of 32 beams (ring tables of fusionlab.corrupt.lidar)
#   python -m fusionlab corruption=beams_reducing corruption.severity=1|2|3
name: beams_reducing_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  beams_reducing:
    fn: fusionlab.corrupt.lidar.beams_reducing
    ladder: {keep: [16, 8, 4]}   # severity 1, 2, 3
    params: {table: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
# what the reports show
label: 'Beams ${.severity}'
tex: 'Beams ${.severity}'
tick: 'S${.severity}'
family: beams_reducing
family_title: 'LiDAR beams reducing'  # the family's figure panel title
family_tex: 'Beams reducing'  # its LaTeX column group
family_order: 10  # column group order: the suite's families after the paper's
clean_tick: 'clean'
