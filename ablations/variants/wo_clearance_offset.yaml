# without the clearance offset (Sec. III-A, "Insufficient Motion Clearance"): low targets not raised 0.8 cm
replay: {cleaning: {clearance_offset: {enabled: false}}}
