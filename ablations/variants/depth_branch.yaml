# the inverted stream replaced by a depth stream (Sec. III-B alternative design)
model: {color_stream: depth}
