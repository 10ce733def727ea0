# Dark (MultiCorrupt): gamma rescale to a maximum of 0.6 / 0.4 / 0.3, Poisson (scale 250 / 120 / 50) and Gaussian (sigma 0.008 / 0.018 / 0.026) noise
#   python -m fusionlab corruption=dark corruption.severity=1|2|3
name: dark_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  dark:
    fn: fusionlab.corrupt.camera.dark
    ladder: {max_value: [0.6, 0.4, 0.3], poisson: [250.0, 120.0, 50.0], gauss: [0.008, 0.018, 0.026]}   # severity 1, 2, 3
    params: {gamma: 1.5}
# what the reports show
label: 'Dark ${.severity}'
tex: 'Dark ${.severity}'
tick: 'S${.severity}'
family: dark
family_title: 'Darkness'  # the family's figure panel title
family_tex: 'Dark'  # its LaTeX column group
family_order: 16  # column group order: the suite's families after the paper's
clean_tick: 'clean'
