# without the IK retreat (Sec. III-A, "Inverse Kinematics Limits"): keyframes near the kinematic limits kept
replay: {cleaning: {ik_retreat: {enabled: false}}}
