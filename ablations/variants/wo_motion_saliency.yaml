# without the motion-saliency filter (Sec. III-A, "Repetitive Motions"): demo-aug samples too close to their target kept
replay: {cleaning: {motion_saliency: {enabled: false}}}
