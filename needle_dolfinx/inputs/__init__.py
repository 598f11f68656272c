"""What a user hands a command besides the scene: their files, read safely
(:mod:`.files`), and measured recordings and their column specs (:mod:`.recording`)."""
