# without via-point keyframes (Sec. III-A, "Collision Avoidance Breakdowns"): colliding straight motions kept
replay: {cleaning: {via_points: {enabled: false}}}
