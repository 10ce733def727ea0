# LiDAR field-of-view loss (Yu et al., Dong et al.): keep +-90 / +-60 / +-45 deg of azimuth about the forward axis
#   python -m fusionlab corruption=fov_loss corruption.severity=1|2|3
name: fov_loss_s${.severity}
severity: 2   # 1 | 2 | 3: which step of each effect's ladder
misalign: {trans: 0.0, rot: 0.0, space: metric}   # compose, e.g. corruption.misalign.rot=1
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}
points: {keep: null}
effects:
  fov_loss:
    fn: fusionlab.corrupt.lidar.fov_loss
    ladder: {half_angle: [90.0, 60.0, 45.0]}   # severity 1, 2, 3
    params: {}
# what the reports show
label: 'FOV loss ${.severity}'
tex: 'FOV loss ${.severity}'
tick: 'S${.severity}'
family: fov_loss
family_title: 'LiDAR field-of-view loss'  # the family's figure panel title
family_tex: 'FOV loss'  # its LaTeX column group
family_order: 21  # column group order: the suite's families after the paper's
clean_tick: 'clean'
