# Brightness (MultiCorrupt): HSV value + 0.5 / 0.6 / 0.7
#   python -m fusionlab corruption=brightness corruption.severity=1|2|3
name: brightness_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  brightness:
    fn: fusionlab.corrupt.camera.brightness
    ladder: {delta: [0.5, 0.6, 0.7]}   # severity 1, 2, 3
    params: {}
# what the reports show
label: 'Brightness ${.severity}'
tex: 'Brightness ${.severity}'
tick: 'S${.severity}'
family: brightness
family_title: 'Brightness'  # the family's figure panel title
family_tex: 'Brightness'  # its LaTeX column group
family_order: 15  # column group order: the suite's families after the paper's
clean_tick: 'clean'
