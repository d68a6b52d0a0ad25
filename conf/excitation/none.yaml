# Excitation (python -m pgnn.generate|train excitation=<name>): what is added to the controller's
# torque during generation (pgnn/sim/excitation.py, docs/data.md "Excitation"). Every
# environment takes this file as its `excitation` node (conf/env/<env>.yaml), as it takes
# the regime; pgnn.train also has it as the top-level `excitation` (results.json records
# its name). An explicit env.excitation.* (scenario.envs.<env>.excitation.*) override wins.
#
# none: the applied torque is the controller's, as it always was. Left out of the dataset
# hash (pgnn/data/dataset.py config_hash), so every dataset made before excitation existed
# keeps its hash and its arrays, bit for bit.
name: none
