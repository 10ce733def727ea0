# Where results and caches live. FUSIONLAB_OUTPUT overrides the root (tests use a temp dir).
root_dir: ${oc.env:FUSIONLAB_ROOT,.}
output_dir: ${oc.env:FUSIONLAB_OUTPUT,${paths.root_dir}/outputs}
cache_dir: ${paths.output_dir}/cache
