# without cross-task mixup (Table I, "w/o CTM")
augment: {mixup: {cross_task: false}}
