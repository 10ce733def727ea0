# Snow on both sensors (MultiCorrupt): (snowfall mm/h, terminal velocity m/s) = (0.5, 1.2) / (2.5, 1.6) / (1.5, 0.4)
#   python -m fusionlab corruption=snow corruption.severity=1|2|3
name: snow_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  snow:
    fn: fusionlab.corrupt.weather.snow
    ladder: {rate: [0.5, 2.5, 1.5], velocity: [1.2, 1.6, 0.4]}   # severity 1, 2, 3
    params: {hit_coeff: 0.002, loss_coeff: 0.002, particle_intensity: 0.1, flakes: 20.0}
# what the reports show
label: 'Snow ${.severity}'
tex: 'Snow ${.severity}'
tick: 'S${.severity}'
family: snow
family_title: 'Snow'  # the family's figure panel title
family_tex: 'Snow'  # its LaTeX column group
family_order: 13  # column group order: the suite's families after the paper's
clean_tick: 'clean'
