cam0: [this is: not, {valid
