import csv, sys
def load(p):
    return {(r["map"], r["n"], r["run"]): r for r in csv.DictReader(open(p))}
a=load(sys.argv[1] + "/runs.csv")
for other in sys.argv[2:]:
    b=load(f"{other}/runs.csv")
    for n in sorted({k[1] for k in a}):
        keys=[k for k in a if k[1]==n and k in b]
        s=lambda r: r["success"] == "1"
        win=sum(1 for k in keys if s(b[k]) and not s(a[k])); loss=sum(1 for k in keys if s(a[k]) and not s(b[k]))
        print(other, "n =", n, "runs", len(keys), "gains", win, "losses", loss)
