# Trajectory split and batching (paper 5.2.2-5.2.3).
batch_size: 16           # training batch (paper)
eval_batch_size: 8192    # validation/test batch; changes speed only
steps_per_block: 64      # training minibatches per Lightning step (stepped one by one); speed only
split_seed: 0            # data seed, a fold: fixes each env's test trajectories whatever the training seed;
                         # folds 0..9 (at test_fraction 0.1) have disjoint test sets: -m data.split_seed=0,1,2,3,4
test_fraction: 0.1       # of each trained-on env's trajectories held out for testing (paper); an env the
                         # scenario only tests on (transfer target) is tested on all its trajectories
val_fraction: 0.2        # of the remaining 90% used for validation (paper: 80:20)
train_trajectories: null # train+validate on only N of each trained-on env's non-test trajectories (nested
                         # subsets of one order, same test set; N >= 2); null: all (54 at the defaults)
