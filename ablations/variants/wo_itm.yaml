# without intra-task mixup (Table I, "w/o ITM")
augment: {mixup: {intra_task: false}}
