# without curvature-peak keyframes (Sec. III-A, "Lack of Intermediate Motions"): no intermediate keyframes
replay: {cleaning: {curvature_peaks: {enabled: false}}}
