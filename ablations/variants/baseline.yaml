# RVT-2-like baseline: conventional sampling, no cleaning, no colour inversion, no mixup
replay: {strategy: conventional, clean: false}
model: {color_stream: none}
augment: {mixup: {intra_task: false, cross_task: false}}
