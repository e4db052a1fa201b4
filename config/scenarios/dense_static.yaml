# Sec. IV.A (i) Dense Static: 300 static boxes and cylinders (the WorldConfig defaults).
name: dense_static
