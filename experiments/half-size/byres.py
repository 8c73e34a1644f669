import json, sys, collections, glob, os
f = max(glob.glob("/work/runs/prof2/p*.json"), key=os.path.getmtime)
ev = [e for e in json.load(open(f)) if e.get("cat") == "Node" and e["name"].endswith("_kernel_time")]
ev = ev[len(ev)//4:]
res = collections.Counter(); top = collections.Counter()
def cls(shape):
    try:
        dims = list(shape[0].values())[0]
    except Exception: return "?"
    s = str(dims)
    for key, name in (("1248", "full"), ("624", "half"), ("312", "1/4"), ("156", "1/8"), ("78", "1/16")):
        if key in s: return name
    return "other " + s[:30]
for e in ev:
    n = e["name"][:-len("_kernel_time")]
    c = cls(e["args"].get("output_type_shape"))
    res[c] += e["dur"]
    if n.count("/") <= 1: top[(c, e["args"].get("op_name"))] += e["dur"]
T = sum(res.values())
for k, v in res.most_common(): print(f"{k:30s} {100*v/T:5.1f} %")
print("-- top level by res/op")
for k, v in top.most_common(25): print(f"{str(k):40s} {100*v/T:5.1f} %")
