# random point reduction: keep round(0.5 N) points per sweep
name: points50
misalign: {trans: 0.0, rot: 0.0, space: metric}   # trans: metres (U(-a,a)^3), rot: degrees (U(-b,b)^3)
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}    # keep: 16 | 4 | 1 (null = all beams)
points: {keep: 0.5}                             # fraction of points kept per sweep, in (0, 1]
# what the reports show (Markdown column, LaTeX column, figure tick) and where the column goes
label: '50 %'
tex: '50\%'
tick: '50%'
family: points
severity: 3  # position on the family's axis
clean_tick: '100%'  # the clean column's tick on that axis
family_title: 'LiDAR point reduction'  # the family's figure panel title
family_tex: 'LiDAR points'  # its LaTeX column group
family_order: 3  # column group order (lower first; families without one come last)
