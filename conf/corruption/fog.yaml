# Fog on both sensors (MultiCorrupt): extinction alpha 0.02 / 0.03 / 0.06 1/m = visibility 150 / 100 / 50 m;
# camera veil: ImageNet-C fog levels 1-3 (thickness, decay)
#   python -m fusionlab corruption=fog corruption.severity=1|2|3
name: fog_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  fog:
    fn: fusionlab.corrupt.weather.fog
    ladder: {alpha: [0.02, 0.03, 0.06], thickness: [1.5, 2.0, 2.5], decay: [2.0, 2.0, 1.7]}   # severity 1, 2, 3
    params: {noise_floor: 0.05, scatter: 0.2, range_noise: 2.0, airlight: 0.8}   # range_noise: sigma = range_noise * alpha (m); airlight: the depth blend's grey
# what the reports show
label: 'Fog ${.severity}'
tex: 'Fog ${.severity}'
tick: 'S${.severity}'
family: fog
family_title: 'Fog'  # the family's figure panel title
family_tex: 'Fog'  # its LaTeX column group
family_order: 12  # column group order: the suite's families after the paper's
clean_tick: 'clean'
