# Where pgnn reads and writes. Relative paths are relative to the directory the command
# is started from (Hydra does not change the working directory).
output_dir: outputs
data_dir: ${oc.env:PGNN_DATA_DIR,${paths.output_dir}/datasets}
