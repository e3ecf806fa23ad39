# without the colour inversion branch (Table III, "w/o CIB"): RGB stream only
model: {color_stream: none}
